"""The operator console (Textual) and the ``flinglab`` command line that wires every package."""
