"""Figures for checking a learned skill: what a user of the method looks at.

- ``paths``: the demonstrations, the reproduction in the new situation (motion ``x``, virtual
  attractor, stochastic samples), the situation's frames, and the model's Gaussians projected
  into that situation (ellipses at 1 and 2 standard deviations; ellipsoids in 3-D). Does the
  motion go where the demos went, relative to the frames that matter? ``paths_and_projections``
  draws 3-D data three times: the 3-D view, the top (x-y) and the side (x-z) view.
- ``attractor_tube``: per dimension, the attractor with its +-2 std band over time (Fig. 3d of
  the paper): where the motion must be precise (narrow) and where it may vary (wide).
- ``relevance``: which candidate frame drives the motion when (Fig. 5 of the paper).
- ``log_likelihood``: EM convergence.
- ``live``: a run on the robot (reproducer telemetry) against the plan, over the robot's time:
  how the springs track the attractor and absorb a push (marked), in which lifecycle state
  (shaded).
- ``ticks_3d``: tick labels a 3-D axes can hold, for figures of one's own.
- ``save_all`` writes all but ``live``; ``python -m skillspring.plot --help`` does it from files.

Axes carry their units: positions in m, times in s, stiffness in N/m; relevance has none.
Nothing is recomputed here: the figures draw what the trainer computed (``Reproduction`` and
``Model``). Needs matplotlib (``pip install 'skillspring[plot]'``); no display is used.

The modules: ``offline`` (the figures of a plan and ``save_all``), ``telemetry`` (``live``),
``common`` (matplotlib on demand, the colors and units every figure shares) and ``cli`` (the
command line). The MuJoCo picture of a recording is ``skillspring.render``.
"""

from __future__ import annotations

from .cli import load_frames, main
from .offline import attractor_tube, log_likelihood, paths, paths_and_projections, relevance, save_all, ticks_3d
from .telemetry import live

__all__ = ["paths", "paths_and_projections", "attractor_tube", "relevance", "log_likelihood", "live", "save_all",
           "ticks_3d", "load_frames", "main"]  # fmt: skip
