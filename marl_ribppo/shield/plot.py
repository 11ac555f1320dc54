"""placeholder"""

from __future__ import annotations


def plot_shield(out, params=None, scene=None):  # type: ignore[no-untyped-def]
    raise NotImplementedError
