"""Dataset loaders, scene generation, COLMAP and EXR tools (later issues)."""
