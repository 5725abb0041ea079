"""Command-line front end (thin: parse, load config, call the library)."""
