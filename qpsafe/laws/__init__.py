"""Control laws: resolved-rate endpoint control (eq. 5, 7-9) and the fixture laws (paper | qp)."""
