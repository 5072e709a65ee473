"""Run configs shipped with sulpes (installed as the package data ``sulpes.configs``)."""
