"""Stage settings from config: a dataclass built from a dict whose unknown keys are an error."""

import dataclasses


def settings_from_dict(cls, d: dict | None, section: str):
    """cls(**d) for a settings dataclass; keys that are not fields raise a ValueError naming `section`."""
    d = dict(d or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{section}: unknown settings {unknown}; known: {sorted(names)}")
    return cls(**d)
