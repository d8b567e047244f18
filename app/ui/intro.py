"""The first lines of the panel: what the page is, what to drag, and what the drawings mean."""

from __future__ import annotations

import viser

INTRO = """### tb-demo: task-priority control, live
A controller moves the robot to the **target** while it keeps its other tasks (avoid obstacles, point, stay
dexterous). **Drag the arrows** of the gizmo on the red ball to move the target; on the arm, the **rings** of the
small gizmo turn the pointing direction. Drag a blue sphere's arrows to move that obstacle.
"""
LEGEND = """| drawing | meaning |
|---|---|
| red ball, arrows | the target (arrows along the world axes) |
| blue spheres | obstacles |
| yellow cone | the pointing task's allowed cone |
| green ellipsoid | manipulability at the end effector |
| blue line / red line | end-effector trail / target path |
| red segment, magenta arrow | the robot's point nearest an obstacle, and its repulsion |
| black dots | control points |
"""


class Intro:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.markdown = gui.add_markdown(INTRO)
        with gui.add_folder("Legend", expand_by_default=False):
            self.legend = gui.add_markdown(LEGEND)
