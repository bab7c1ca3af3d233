"""Robot descriptions as data (TOML/URDF files under robots/data) and their loader."""
