"""The simulated MPL: a MuJoCo plant with backlash and the paper's sensors (Sec. II-B)."""
