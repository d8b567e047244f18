"""Robots: the pinocchio model cache (`model`), the papers' robots (`papers`), any arm from a URDF (`urdf`, with
the `catalog` of example-robot-data's arms) and frames relative to another link (`relative_frames`)."""
