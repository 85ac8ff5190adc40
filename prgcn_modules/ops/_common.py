"""The ops' input checks and padding masks now live in :mod:`prgcn_modules._validation`.

These names are the same objects, re-exported so that ``from ._common import ...`` keeps
working; new code imports them from ``prgcn_modules._validation``.
"""

from __future__ import annotations

from .._validation import (
    capturing_graph,
    check_cloud,
    check_finite_valid,
    check_index,
    check_index_range,
    valid_mask,
    zero_padding,
)

__all__ = [
    "capturing_graph",
    "check_cloud",
    "check_index",
    "check_index_range",
    "valid_mask",
    "check_finite_valid",
    "zero_padding",
]
