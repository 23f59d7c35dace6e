"""One colour per method, the same in every panel, the 3D view, the report and the plots.

Built-in methods take fixed colours from the Okabe-Ito palette, which stays
distinguishable under the common forms of colour blindness; its black is the
true arm's, so ``hold`` and ``extrapolate2`` take a dark brown and a violet
chosen to stay as far from all of them.  A plug-in takes
a colour from Paul Tol's colour-blind-safe "muted" palette, chosen by a hash
of its name, so it is the same in every run and on every machine; when two
methods of one run would share a colour, :func:`method_colors` moves the later
one (in name order) to the next free slot.
"""

from __future__ import annotations

import hashlib

from telerecon.local.registry import built_in_stages

RGB = tuple[int, int, int]

#: the built-in methods (Okabe & Ito 2008): each stage carries its own (local/stages/)
BUILT_IN_COLORS: dict[str, RGB] = {n: s.color for n, s in built_in_stages().items()
                                   if s.color is not None}
#: plug-ins (Tol's "muted" scheme)
PLUGIN_COLORS: tuple[RGB, ...] = (
    (51, 34, 136), (136, 204, 238), (68, 170, 153), (17, 119, 51), (153, 153, 51),
    (221, 204, 119), (204, 102, 119), (136, 34, 85), (170, 68, 153))

TRUE_COLOR: RGB = (30, 30, 30)
REF_COLOR: RGB = (150, 150, 150)
RECEIVED_COLOR: RGB = (230, 159, 0)  # Okabe-Ito orange: the sample as it arrived
SMDO_COLOR: RGB = (148, 103, 189)
E2_COLOR: RGB = (140, 86, 75)


def _slot(name: str) -> int:
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "big") % len(PLUGIN_COLORS)


def method_color(method: str) -> RGB:
    """The colour of ``method`` (0-255 RGB); stable across runs."""
    if method in BUILT_IN_COLORS:
        return BUILT_IN_COLORS[method]
    return PLUGIN_COLORS[_slot(method)]


def method_colors(methods: list[str] | tuple[str, ...]) -> dict[str, RGB]:
    """A colour for each method of one run, no two the same while the palette lasts."""
    out = {m: BUILT_IN_COLORS[m] for m in methods if m in BUILT_IN_COLORS}
    taken: set[int] = set()
    for m in sorted(m for m in methods if m not in BUILT_IN_COLORS):
        slot = _slot(m)
        for k in range(len(PLUGIN_COLORS)):
            if (slot + k) % len(PLUGIN_COLORS) not in taken:
                slot = (slot + k) % len(PLUGIN_COLORS)
                break
        taken.add(slot)
        out[m] = PLUGIN_COLORS[slot]
    return {m: out[m] for m in methods}
