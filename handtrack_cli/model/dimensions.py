"""model.dimensions."""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Mapping

from ..errors import FormatError, check_format_header, read_user_file
from ..pose import FINGERS

HAND_FORMAT = "handtrack-hand"
DEFAULT_MODEL = "hand_right.toml"


# --- the dimensions file -------------------------------------------------------------------------
def _vec(tree: Mapping, key: str, n: int, where: str, path, positive: bool = False) -> list[float]:
    v = tree.get(key)
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise FormatError(f"{where}.{key} must be a list of {n} numbers", path)
    if positive and min(v) <= 0:
        raise FormatError(f"{where}.{key} must be > 0", path)
    return [float(x) for x in v]


def _num(tree: Mapping, key: str, where: str, path, positive: bool = False) -> float:
    v = tree.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise FormatError(f"{where}.{key} must be a number", path)
    if positive and v <= 0:
        raise FormatError(f"{where}.{key} must be > 0", path)
    return float(v)


def _table(tree: Mapping, key: str, where: str, path) -> Mapping:
    v = tree.get(key)
    if not isinstance(v, dict):
        raise FormatError(f"missing table [{(where + '.') if where else ''}{key}]", path)
    return v


def read_dimensions(path: str | Path | None = None) -> tuple[dict, str]:
    """Read and validate a hand dimensions TOML file (None = the packaged ``hand_right.toml``).

    Returns ``(dimensions, source)``: the validated table in millimetres and degrees, and the
    file's name for messages. Raises :class:`FormatError` naming the file and the key.
    """
    if path is None:
        text = resources.files("handtrack_cli.data").joinpath(DEFAULT_MODEL).read_text()
        source = f"packaged:{DEFAULT_MODEL}"
    else:
        source = str(path)
        text = read_user_file(path, "hand model file", FormatError)
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FormatError(f"not valid TOML ({e})", source) from None
    check_format_header(tree, HAND_FORMAT, 1, source, FormatError)
    d: dict = {"name": str(tree.get("name", "")),
               "hand_length_mm": _num(tree, "hand_length_mm", "", source, True),
               "hand_breadth_mm": _num(tree, "hand_breadth_mm", "", source, True)}
    palm = _table(tree, "palm", "", source)
    d["palm"] = {"proximal_y_mm": _num(palm, "proximal_y_mm", "palm", source),
                 "distal_y_mm": _num(palm, "distal_y_mm", "palm", source),
                 **{k: _vec(palm, k, n, "palm", source, True) for k, n in (
                     ("proximal_semi_axes_mm", 2), ("distal_semi_axes_mm", 2),
                     ("proximal_cap_mm", 3), ("distal_cap_mm", 3))}}
    if d["palm"]["distal_y_mm"] >= d["palm"]["proximal_y_mm"]:
        raise FormatError("palm.distal_y_mm must be below (more negative than) palm.proximal_y_mm", source)
    pa, da = d["palm"]["proximal_semi_axes_mm"], d["palm"]["distal_semi_axes_mm"]
    if abs(pa[0] / pa[1] - da[0] / da[1]) > 0.01 * pa[0] / pa[1]:
        raise FormatError("palm.distal_semi_axes_mm must have the x/z ratio of palm.proximal_semi_axes_mm "
                          "(the palm cylinder tapers uniformly)", source)
    th = _table(tree, "thumb", "", source)
    d["thumb"] = {"cmc_mm": _vec(th, "cmc_mm", 3, "thumb", source),
                  **{k: _num(th, k, "thumb", source) for k in ("rest_abduction_deg", "rest_palmar_deg", "torsion_deg")},
                  "segment_lengths_mm": _vec(th, "segment_lengths_mm", 3, "thumb", source, True),
                  "radii_mm": _vec(th, "radii_mm", 3, "thumb", source, True),
                  "base_offset_mm": _vec(th, "base_offset_mm", 3, "thumb", source),
                  "base_semi_axes_mm": _vec(th, "base_semi_axes_mm", 3, "thumb", source, True)}
    fingers = _table(tree, "fingers", "", source)
    d["fingers"] = {}
    for f in FINGERS[1:]:
        ft = _table(fingers, f, "fingers", source)
        w = f"fingers.{f}"
        d["fingers"][f] = {"mcp_mm": _vec(ft, "mcp_mm", 3, w, source),
                           "segment_lengths_mm": _vec(ft, "segment_lengths_mm", 3, w, source, True),
                           "radii_mm": _vec(ft, "radii_mm", 4, w, source, True)}
    return d, source
