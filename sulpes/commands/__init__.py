"""The ``sulpes`` command's handlers, one module per group of commands.

:mod:`sulpes.commands.cli` parses the arguments and calls them; each handler returns the exit status
(:mod:`sulpes.commands.common`).

* :mod:`~sulpes.commands.run` — ``run``, ``animate``, ``compare``, ``export``;
* :mod:`~sulpes.commands.studies` — ``reproduce``, ``faults``, ``sweep``, ``study``, ``soak``;
* :mod:`~sulpes.commands.robot` — ``robot inspect``, ``robot sidecar``;
* :mod:`~sulpes.commands.hw` — ``hw run``.
"""

__all__: list[str] = []
