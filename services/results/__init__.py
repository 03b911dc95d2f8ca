"""The result of a comparison: its model, its curves, and readers of older shapes."""
