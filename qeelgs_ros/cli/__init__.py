"""The ``qeelgs`` command line: offline subcommands, ``query`` against a node, ``validate``."""
