"""stages/decode package."""
