"""affosmc."""
