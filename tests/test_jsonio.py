"""Strict JSON for the files the package writes (wbc.jsonio)."""

from __future__ import annotations

import json

import numpy as np

from wbc.jsonio import dumps, jsonable


def test_non_finite_floats_are_null_and_numpy_is_plain() -> None:
    doc = {"a": -np.inf, "b": np.float64("nan"), "c": np.arange(2), "d": (np.int64(3), 1.5), 4: float("inf")}
    assert jsonable(doc) == {"a": None, "b": None, "c": [0, 1], "d": [3, 1.5], "4": None}
    assert dumps(doc) == '{"a": null, "b": null, "c": [0, 1], "d": [3, 1.5], "4": null}'
    assert dumps({"p": json}).startswith('{"p": "<module')  # unknown objects as their str
