"""The article's mathematics (Fig. 2), one small block per module; no I/O, no clocks, no globals.

- :mod:`~crane_hil.control.opspace`: ΣM̂_inv [20] and the regularised ΣM̂ [21]
- :mod:`~crane_hil.control.pose`: the pose error [19] with a proper rotation error
- :mod:`~crane_hil.control.controller`: momentum controller, block A [10], [18]
- :mod:`~crane_hil.control.observer`: momentum observer, block B [13]-[15], [25]
- :mod:`~crane_hil.control.reshaping`: motion reshaping, block C [16], [17], with a stop condition
- :mod:`~crane_hil.control.injury`: the momentum injury criterion [1]
- :mod:`~crane_hil.control.trajectory`: the clamping experiment's command trajectory
- :mod:`~crane_hil.control.pipeline`: the blocks composed into patterns I, II, III
- :mod:`~crane_hil.control.residual`: the generalized-momentum residual (a baseline detector)
- :mod:`~crane_hil.control.strategies`: the strategies by name (patterns and baselines)
- :mod:`~crane_hil.control.params`: the blocks' parameter types and the facts configuration checks

Nothing here imports the configuration; :mod:`crane_hil.config` imports :mod:`.params` (one way).
This package does not import the pipeline itself: use
``from crane_hil.control.pipeline import SafetyController``.
"""
