"""Stage settings from config: a dataclass built from a dict whose unknown keys are an error."""

import dataclasses

# Config keys that were renamed: old name -> new name. An old name is rejected with a pointer to the new one.
RENAMED = {"lam": "screening_weight", "joint_follow": "joints_follow_fit"}


def renamed_keys(config: dict, where: str = "") -> list[str]:
    """Messages naming every renamed key anywhere in the nested dict `config` (empty when there is none)."""
    found = []
    for key, value in config.items():
        if key in RENAMED:
            found.append(f"config key {where}{key} is now {where}{RENAMED[key]}")
        if isinstance(value, dict):
            found += renamed_keys(value, f"{where}{key}.")
    return found


def settings_from_dict(cls, d: dict | None, section: str):
    """cls(**d) for a settings dataclass; keys that are not fields raise a ValueError naming `section`
    (and the new name of a renamed key)."""
    d = dict(d or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    moved = [f"'{k}' is now '{RENAMED[k]}'" for k in unknown if RENAMED.get(k) in names]
    if moved:
        raise ValueError(f"{section}: renamed settings: {', '.join(moved)}")
    if unknown:
        raise ValueError(f"{section}: unknown settings {unknown}; known: {sorted(names)}")
    return cls(**d)
