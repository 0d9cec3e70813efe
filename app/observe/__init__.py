"""Observer experiments: scene variants and the views they are judged in (see docs/variants.md)."""
