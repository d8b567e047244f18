"""The viser page: scene and panel drawn from the session's snapshots at display rate, in a thread of its own.

Every control sends a command to the session (`Session.call`, through `commands.Commands`) and shows the loop's
answer; nothing here touches the simulation. All browsers share the scene and the panel (`server.scene`,
`server.gui`), so a drag or a click in one is seen in all. Scenario-dependent parts (robot, tasks, parameters,
obstacles, plots) are rebuilt when the scenario or what they are built from changes.

Where things are:

- `page.UI`: the composition root (display thread, frame, rebuild);
- `controls`, `status`, `task_panel`, `params_panel`, `obstacles`, `plots`: the panel, top to bottom;
- `scene`: the 3D drawings (robot, EE frame, target, trails, manipulability, proximity, cone);
- `commands`: sending commands and showing rejections; `geometry`: quaternion and polyline helpers.
"""

from app.ui.page import UI

__all__ = ["UI"]
