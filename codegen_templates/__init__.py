"""The jinja2 templates of the generated controllers, one folder per target (package data)."""
