"""The synthetic capture generator: a virtual pianist rendered into calibrated cameras.

The pianist (:mod:`pipeline.synthetic.pianist`) turns notes into the motion of two hands; the
rest makes a capture session of it (cameras, detections, audio, the demo) or a training corpus.
It may run :mod:`pipeline.reconstruction` to measure a session it made.
"""
