"""Where a page draws its text labels and handles: their boxes on the page, in CSS pixels, from the server's scene
nodes projected with the browser's own camera.

viser 1.1.1 draws labels on the GPU (client/src/label/), not as DOM elements, so no DOM box exists to read. A label's
box follows from its layout there (labelLayout.ts): a screen-size label's em is 12 CSS px times its
`font_screen_scale`, the block is the text's advance width by the font's line height (measured in the page with the
label font stack, as GlyphAtlas.ts measures it), padded by 0.2 line heights, and its anchor is the named corner of
the padded block at the projected position. A handle (drei's PivotControls, world-sized: `fixed=False`) is drawn in
the positive octant of its frame within `scale`: arrows of length `scale` along its active axes, plane squares to
0.37 `scale` and rotation arcs of radius 0.65 `scale`; its box is the bounding box of those parts' projections.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from app.ui.geometry import quat_to_matrix
from support.browser import project_to_page

LABEL_FONT_STACK = '-apple-system, BlinkMacSystemFont, "Segoe UI", "Roboto", "Helvetica Neue", Arial, sans-serif'
SCREEN_EM_PX = 12.0
PADDING = 0.2  # of the line height, around a label's text
ARROW_PX = 3.0  # half the width of a gizmo's arrow or arc on the page, beyond its centre line
SLIDER_REACH, ROTATOR_RADIUS = 0.37, 0.65  # of a gizmo's scale (drei's PlaneSlider and AxisRotator)


@dataclass(frozen=True)
class Box:
    name: str
    left: float
    top: float
    right: float
    bottom: float

    def overlaps(self, other: Box) -> bool:
        across = self.left < other.right and other.left < self.right
        return across and self.top < other.bottom and other.top < self.bottom


def world_pose(scene: viser.SceneApi, name: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """(rotation, translation, shown) of a node in the world: its parents' poses composed with its own (a node's
    scale does not reach its children in viser), shown only if it and every parent is visible."""
    R, t, shown = np.eye(3), np.zeros(3), True
    nodes = scene._handle_from_node_name
    parts = name.strip("/").split("/")
    for i in range(1, len(parts) + 1):
        node = nodes.get("/" + "/".join(parts[:i]))
        if node is None:  # a parent viser made on its own: an identity frame
            continue
        t = t + R @ np.asarray(node.position, dtype=float)
        R = R @ quat_to_matrix(np.asarray(node.wxyz, dtype=float))
        shown = shown and bool(node.visible)
    return R, t, shown


def _bounds(name: str, points: list[tuple[float, float]], pad: float) -> Box:
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    return Box(name, min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad)


def handle_outline(handle: viser.TransformControlsHandle) -> list[np.ndarray]:
    """Points (in the handle's frame) that outline the parts of a transform-controls gizmo it draws; empty if it
    draws none (every part disabled)."""
    s, active = float(handle.scale), [bool(a) for a in handle.active_axes]
    points: list[np.ndarray] = []
    axes = np.eye(3)
    if not handle.disable_axes:
        points += [s * axes[i] for i in range(3) if active[i]]
    for i, j in itertools.combinations(range(3), 2):
        if not (active[i] and active[j]):
            continue
        if not handle.disable_sliders:
            points.append(SLIDER_REACH * s * (axes[i] + axes[j]))
        if not handle.disable_rotations:
            arc = np.linspace(0.0, 0.5 * math.pi, 7)
            points += [ROTATOR_RADIUS * s * (math.cos(a) * axes[i] + math.sin(a) * axes[j]) for a in arc]
    return [np.zeros(3), *points] if points else []


def page_boxes(page: Any, client: viser.ClientHandle, scene: viser.SceneApi) -> list[Box]:
    """The page boxes of every shown label and every shown gizmo part of `scene`, seen by `client`'s camera."""
    boxes: list[Box] = []
    labels: list[tuple[str, viser.LabelHandle, tuple[float, float]]] = []
    for name, node in list(scene._handle_from_node_name.items()):
        R, t, shown = world_pose(scene, name)
        if not shown:
            continue
        if isinstance(node, viser.TransformControlsHandle):
            outline = handle_outline(node)
            if outline:
                boxes.append(_bounds(name, [project_to_page(page, client, t + R @ p) for p in outline], ARROW_PX))
        elif isinstance(node, viser.LabelHandle) and node.text and node.font_size_mode == "screen":
            labels.append((name, node, project_to_page(page, client, t)))
    if labels:
        metrics = page.evaluate(
            """([font, texts]) => {
                const ctx = document.createElement("canvas").getContext("2d");
                ctx.font = font;
                const line = ctx.measureText("Mgj");
                const height = line.fontBoundingBoxAscent + line.fontBoundingBoxDescent;
                return texts.map(t => [ctx.measureText(t).width, height]);
            }""",
            [f"{SCREEN_EM_PX}px {LABEL_FONT_STACK}", [label.text for _, label, _ in labels]],
        )
        for (name, label, (x, y)), (width, height) in zip(labels, metrics, strict=True):
            k = float(label.font_screen_scale)
            pad = PADDING * height * k
            w, h = width * k + pad, height * k + pad
            vertical, horizontal = label.anchor.split("-")
            left = x if horizontal == "left" else x - w if horizontal == "right" else x - w / 2
            top = y if vertical == "top" else y - h if vertical == "bottom" else y - h / 2
            boxes.append(Box(name, left, top, left + w, top + h))
    return boxes


def overlapping(boxes: list[Box]) -> list[tuple[Box, Box]]:
    """Every pair of boxes that overlap."""
    return [(a, b) for a, b in itertools.combinations(boxes, 2) if a.overlaps(b)]
