"""Subcommands of the ``flora`` CLI, one module each (see ``flora.cli``)."""
