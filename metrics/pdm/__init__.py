"""NAVSIM's PDM-Closed reference planner (NAVSIM_SCORING.md section 11): graph, paths, forecast, planner.

Import from the submodules (``metrics.pdm.planner``); this package imports nothing itself so
that ``metrics.world`` can use the road graph without a cycle.
"""
