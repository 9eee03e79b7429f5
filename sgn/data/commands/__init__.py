"""Command-line entry points of sgn.data (dispatched by sgn.cli)."""
