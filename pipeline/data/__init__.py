"""The files of a session and of the dataset: reading, checking and writing them.

A session folder (``session.json``, calibration, videos, MIDI, 2D keypoints), its ``results/``
and their records, and the FürElise dataset's pieces. Imports only :mod:`pipeline.core`.
"""
