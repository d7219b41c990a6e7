"""Sensor-aided acquisition (thesis §5, THESIS_NOTES §4): motion recognition → user-Doppler span,
user-Doppler prediction from the user's motion, the two-satellite estimate and the Doppler budget
that turns them into acquisition search windows (:mod:`estimators.aiding.user_doppler`)."""
