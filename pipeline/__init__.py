"""Pure computation for FürElise Studio: no Qt, no rendering.

The command line, the application and the tests all call these modules directly. The packages
are layered; a package imports only those before it in this list (``tests/test_layering.py``
holds the rule):

- :mod:`pipeline.core`: the domain's vocabulary (skeleton, piano, MIDI, hand model, key-press
  metrics) and the plumbing every stage shares (errors, progress, atomic writes, checked readers);
- :mod:`pipeline.data`: the files of a session and of the dataset (session, capture, calibration,
  videos, 2D keypoints, results and their records, dataset pieces);
- :mod:`pipeline.reconstruction` (capture: sync, detection, triangulation, filtering, fitting,
  MIDI-based IK, evaluation, fingering) and :mod:`pipeline.synthesis` (new scores: retrieval,
  diffusion, physics, policies), which never import each other;
- :mod:`pipeline.synthetic`: the virtual pianist and the synthetic capture generator, which may
  run the reconstruction to measure it;
- :mod:`pipeline.stages` and :mod:`pipeline.process`: the stage registry and the workflow that
  runs stages on a session.

See ``docs/architecture.md``.
"""
