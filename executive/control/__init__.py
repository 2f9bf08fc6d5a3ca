"""Position control room: offline LQG/LTR design (python-control) and a numpy-only runtime controller."""
