"""Helpers shared by the tests."""

from __future__ import annotations

from typing import Any

import numpy as np


def assert_same(left: Any, right: Any, path: str = "") -> None:
    """Assert that two nested structures of dicts, lists, arrays and scalars are equal (arrays exactly)."""
    if isinstance(left, dict):
        assert isinstance(right, dict) and left.keys() == right.keys(), f"{path}: keys {left.keys()} != {right}"
        for key in left:
            assert_same(left[key], right[key], f"{path}.{key}")
    elif isinstance(left, list | tuple):
        assert len(left) == len(right), f"{path}: {left} != {right}"
        for index, (a, b) in enumerate(zip(left, right, strict=True)):
            assert_same(a, b, f"{path}[{index}]")
    elif isinstance(left, np.ndarray):
        np.testing.assert_array_equal(left, right, err_msg=path)
        assert np.asarray(left).dtype == np.asarray(right).dtype, f"{path}: {left.dtype} != {right.dtype}"
    else:
        assert left == right, f"{path}: {left!r} != {right!r}"


def without_wall_time(infos: list[dict]) -> list[dict]:
    """Copies of VecEnv infos without Monitor's wall-clock ``t``."""
    out = []
    for info in infos:
        info = dict(info)
        if "episode" in info:
            info["episode"] = {key: value for key, value in info["episode"].items() if key != "t"}
        out.append(info)
    return out
