"""Maps the filter runs on: the tile grid, the embedded tile DB and its builder, road maps."""
