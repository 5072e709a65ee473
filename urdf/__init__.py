"""Robot descriptions shipped with sulpes (installed as the package data ``sulpes.urdf``)."""
