# Makes tests/conftest.py's fixtures visible to every package's own tests/ folder.
pytest_plugins = ["tests.conftest"]
