"""The digital speaker: a procedural, articulated head that knows the truth (DESIGN section 6)."""
