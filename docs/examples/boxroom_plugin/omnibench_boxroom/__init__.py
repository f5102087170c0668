"""Example omnibench plugin (docs/extending.md): one module per extension point."""
