"""crest: model-based force estimation for continuum robots (Aloi, 2022)."""

__version__ = "0.1.0"
