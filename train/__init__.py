"""Thin command-line scripts: parse a config, call the library."""
