"""Synthesis (paper section 4): hand motion for a score never seen.

Holds music-based retrieval (eq. 4), the diffusion model over 120-frame windows, the MuJoCo
piano and hands, and the policies trained on them. Imports :mod:`pipeline.core` and
:mod:`pipeline.data` only, never :mod:`pipeline.reconstruction`; it is the only package that may
import ``mujoco`` or reinforcement-learning libraries. It reads its training motion as dataset
pieces (:mod:`pipeline.data.dataset`), whether captured or made by :mod:`pipeline.synthetic`.
"""
