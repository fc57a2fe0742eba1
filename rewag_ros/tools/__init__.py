"""Programs built on every layer below the CLI: the demo, benchmarks, the fuzz benchmark."""
