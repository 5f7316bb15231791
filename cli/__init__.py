"""The ``pkm`` command-line interface (Typer): one module per command, mounted by ``main``."""
