"""Drive it yourself: a browser cockpit over the headless simulator, with the Udacity simulator's two modes.

``drivelab cockpit`` serves a page on 127.0.0.1: the cameras, the top-down view, the track map and
the telemetry, live. In training mode a person drives (keyboard, mouse or gamepad) and the record
button writes a Udacity log; in autonomous mode a pilot drives and a key takes over from it, counted
as an intervention. :mod:`.modes` is the state machine, :mod:`.manual` the person's hands,
:mod:`.session` the drive, :mod:`.protocol` the messages and :mod:`.server` the real-time server.
"""
