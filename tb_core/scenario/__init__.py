"""Scenarios: the typed schema (`schema`) and the files (`files`, with their dotted `keys`), the `arm_teleop` kind,
the running `simulation` with what a viewer may edit live (`live_edits`), its `trace` and columns (`trace_layout`),
and the papers' `figures`."""
