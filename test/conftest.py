"""Suite-wide: this directory is on sys.path (pytest's rootdir conftest), so every test directory
imports the shared helpers here (child_runs)."""
