"""Capture (paper section 3, appendix A): from synced videos and MIDI to hand motion.

Sync, 2D detection and keypoint import, DLT + RANSAC triangulation, filtering, hand model
fitting, MIDI-based IK, evaluation and the fingering read from motion. Imports
:mod:`pipeline.core` and :mod:`pipeline.data`, never :mod:`pipeline.synthesis`.
"""
