"""The first lines of the panel: what the page is, what to drag, and what the drawings mean."""

from __future__ import annotations

import viser

from app.ui.shortcuts import keys_help

INTRO = """### tb-demo: task-priority control, live
A controller moves the robot's hand to the **target** while it keeps its other tasks (avoid obstacles, point, stay
dexterous). **The red ball with arrows is the target. Drag the arrows** to move it. **Click** a blue sphere (an
obstacle) to select it and drag its arrows. The line to the nearest obstacle, with its distance, is the critical
pair. **Drag handles** shows the handles at the hand: the rings and rim arrow of the yellow pointing cone (its
direction and half-angle), the eps1 and eps2 rings with their arrows.
"""
LEGEND = """| drawing | meaning |
|---|---|
| red ball, arrows | the target (arrows along the world axes) |
| blue spheres | obstacles |
| yellow cone | the pointing cone; with Drag handles, rings at its apex turn its axis, an arrow on its rim its angle |
| green ellipsoid | manipulability at the end effector |
| blue line / red line | end-effector trail / target path |
| grey / orange / red segment, distance | critical pair: clear / within eps2 (avoiding) / within eps1 |
| thin orange / red segments | the other pairs the avoidance acts on (distances > 1): within eps2 / eps1 |
| orange / red ring, arrow (Drag handles) | eps2 / eps1 around the critical point; drag the arrow to change it |
| magenta arrow | the repulsion pushing the critical point away |
| black dots | control points |
"""


class Intro:
    """The intro and the legend as two tabs: each tab shows its text whenever it is chosen. A collapsed folder, as
    the legend was, shows as an empty bordered box until it is opened, and an open one pushes the controls down."""

    def __init__(self, gui: viser.GuiApi) -> None:
        tabs = gui.add_tab_group()
        with tabs.add_tab("About", icon=viser.Icon.INFO_CIRCLE):
            self.markdown = gui.add_markdown(f"{INTRO}\n{keys_help()}\n")
        with tabs.add_tab("Legend", icon=viser.Icon.LIST):
            self.legend = gui.add_markdown(LEGEND)
