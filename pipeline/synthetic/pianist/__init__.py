"""The virtual pianist: from notes to the motion of two hands playing them.

``perform`` runs the stages in order: split the notes between the hands (unless the score says),
finger each hand's notes, plan fingertip and wrist targets, and solve the hand poses.
"""
