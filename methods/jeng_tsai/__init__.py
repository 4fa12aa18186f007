"""The parts of ``jeng-tsai-2008`` (:mod:`omnibench.methods.jeng_tsai_2008`, the method itself), one job per module.

- :mod:`.tsai_coplanar`: Tsai's single-view coplanar calibration (the rim ring's pose, sec. 3.2).
- :mod:`.ring`: the rim ring's pixels, the model's parameters from its pose (sec. 3.3), the gauge it fixes.
- :mod:`.ring_start`: the start from the ring, its choice of ``f`` and the boards posed through the exact model.
- :mod:`.ring_problem`: the ring's points as an extra residual block of the refinement's problem.
- :mod:`.back_projection`: the paper's analytic back-projection (sec. 4), transcribed.
"""
