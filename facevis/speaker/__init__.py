"""The digital speaker: a procedural, articulated head that knows the truth (docs: digital_speaker)."""
