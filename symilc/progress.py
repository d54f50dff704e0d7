"""The one progress bar: tqdm on stderr, shown only on a terminal unless asked for (``progress=True``)."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(total: int, description: str, enabled: bool | None = None) -> tqdm:
    """A tqdm bar of ``total`` steps on stderr, removed when closed; every step is drawn (a step can be quicker than
    tqdm's default 0.1 s between draws, and the step names are what the bar is for).

    Parameters
    ----------
    total : int
        The number of steps (``bar.update()`` once per step).
    description : str
        The label in front of the bar, e.g. "learn".
    enabled : bool or None
        True shows it, False hides it, None (default) shows it only when stderr is a terminal.

    Returns
    -------
    tqdm
        The bar; ``set_postfix_str`` says what the current step is, ``close`` ends it.
    """
    return tqdm(total=total, desc=description, file=sys.stderr, leave=False, dynamic_ncols=True, mininterval=0,
                disable=None if enabled is None else not enabled)
