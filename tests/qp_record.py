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
