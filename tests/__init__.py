"""Test suite; a package so tests and scripts can share ``tests.synthetic``."""
