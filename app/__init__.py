"""tb-demo application: the headless runner and the live teleoperation server."""
