"""An nkbench model that lives in its own package (see README.md)."""

from nkbench_example_model.model import ExampleGRU, ExampleGRUConfig

__all__ = ["ExampleGRU", "ExampleGRUConfig"]
