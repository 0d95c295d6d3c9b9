"""A progress bar that is silent when stderr is not a terminal (CI logs stay short)."""

from __future__ import annotations

import sys

__all__ = ["progress_bar"]


def progress_bar(total: int, desc: str = "", *, force: bool = False):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", leave=False,
                disable=not (force or sys.stderr.isatty()), mininterval=0.5)
