"""The largest constraint violations the QP tests saw (printed at the end of the test session)."""

WORST = {
    "linear row, safe state (m)": 0.0,            # max over ticks of g·q̇·dt − γ(d − m), rows re-derived
    "margin intrusion at q + q̇·dt (m)": 0.0,      # max of (m_c − true distance) after a tick
    "breach at q + q̇·dt (m)": 0.0,                # max of (radius − true distance): must stay 0
    "ticks checked": 0,
}


def note(key: str, value: float) -> None:
    if value > WORST[key]:
        WORST[key] = float(value)


def merge(other: dict) -> None:
    """Fold another process's WORST into this one (pytest-xdist: each worker records its own tests'
    figures; the controller prints them all): counts add up, "least ..." figures take the minimum,
    every other figure the maximum."""
    for key, value in other.items():
        if key == "ticks checked":
            WORST[key] = WORST.get(key, 0) + int(value)
        elif key.startswith("least "):
            WORST[key] = min(WORST.get(key, float("inf")), float(value))
        else:
            WORST[key] = max(WORST.get(key, 0.0), float(value))
