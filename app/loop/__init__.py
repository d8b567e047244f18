"""The live loop and what runs it: the loop itself (`loop.py`), its timer (`timer.py`), what says it is alive
(`liveness.py`) and its child process (`process.py`). Supervisors stand apart: app/session.py (the shared session)
and app/visitors.py (visitors' sessions, in hosts: app/host.py)."""
