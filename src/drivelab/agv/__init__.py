"""Learned obstacle perception for the AGV behaviour (issue 10): the camera model behind the two-stage warning."""
