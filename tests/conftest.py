import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("CI", "1")  # the rerun CLI sends no analytics with CI set
os.environ.setdefault("MPLBACKEND", "Agg")
