"""thorax_cli: the typer app (`thorax`). Thin: parses options and calls the library."""
