"""The simulated MPL: a MuJoCo plant with backlash and the paper's sensors (Sec. II-B).

``Plant`` (:mod:`.plant`), the MJCF generator (:mod:`.mjcf`), the sensor model (:mod:`.sensors`),
``[sim]``/``[sensors]`` (:mod:`.params`), ``qpsafe validate`` (:mod:`.validate`, :mod:`.report`) and
``qpsafe calibrate`` (:mod:`.calibrate`). Imported lazily: loading a set-up does not load MuJoCo.
"""

from __future__ import annotations

__all__ = ["Plant", "SensorParams", "SimParams", "Truth"]


def __getattr__(name: str):
    if name in ("Plant", "Truth"):
        from . import plant

        return getattr(plant, name)
    if name in ("SensorParams", "SimParams"):
        from . import params

        return getattr(params, name)
    raise AttributeError(name)
