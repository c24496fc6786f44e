"""The test suite: a package only so that tests/conftest.py imports without its folder
shadowing the project's packages (tests/agents would hide agents)."""
