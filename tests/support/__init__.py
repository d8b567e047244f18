"""Helpers the tests share: a headless browser, random robot states, the reference step and solvers."""
