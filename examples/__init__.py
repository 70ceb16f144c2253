"""Example controller specs (package data: the paper reproductions read them)."""
