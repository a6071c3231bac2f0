"""The perspective model: the camera-target dynamics in image coordinates (Chapter 2) and closed-form motions."""
