"""A URDF arm's meshes stand out from the page's white background: no link is drawn lighter than LIGHTEST."""

from __future__ import annotations

import numpy as np
import pytest

from app.ui.robot_meshes import LIGHTEST, _mesh_file, against_the_page, urdf_visuals, visual_mesh
from tb_core.robot.urdf import load_arm

BT709 = np.array([0.2126, 0.7152, 0.0722])


def _luminance(rgba: np.ndarray) -> np.ndarray:
    return (rgba[:, :3].astype(float) / 255.0) @ BT709


def test_light_colours_are_darkened_to_the_bound_and_dark_ones_kept() -> None:
    """White and a light grey come out at LIGHTEST's luminance (within a rounding step) with their hue (r = g = b)
    and alpha kept; orange, dark grey and black come out as they went in."""
    rgba = np.array(
        [[255, 255, 255, 255], [230, 230, 230, 128], [245, 140, 20, 255], [70, 70, 78, 255], [0, 0, 0, 255]],
        dtype=np.uint8,
    )
    out = against_the_page(rgba)
    np.testing.assert_allclose(_luminance(out[:2]), LIGHTEST, atol=1.0 / 255)
    assert (out[:2, 0] == out[:2, 1]).all() and (out[:2, 1] == out[:2, 2]).all()
    np.testing.assert_array_equal(out[:, 3], rgba[:, 3])
    np.testing.assert_array_equal(out[2:], rgba[2:])


def test_the_panda_is_drawn_darker_than_the_page() -> None:
    """The Panda's mesh files hold colours lighter than LIGHTEST (its white links); every face of its display meshes
    is at most LIGHTEST (within a rounding step), and its darkest colour is the file's."""
    arm = load_arm("panda")
    visuals = [v for v in urdf_visuals(arm.source) if v.path is not None]
    files = np.concatenate([np.asarray(_mesh_file(str(v.path)).visual.face_colors) for v in visuals])
    drawn = np.concatenate([np.asarray(visual_mesh(v).visual.face_colors) for v in visuals])
    assert _luminance(files).max() > LIGHTEST + 0.1
    assert _luminance(drawn).max() <= LIGHTEST + 1.0 / 255
    assert _luminance(drawn).min() == pytest.approx(_luminance(files).min())
