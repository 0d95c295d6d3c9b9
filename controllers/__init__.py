"""Controllers designed on the analytic models of :mod:`quadsim`.

Every controller is a callable ``ctrl(z, i) -> u`` (state, step index ->
thrusts).  Controllers never import MuJoCo: they see the plant only through
the state they are given.
"""
