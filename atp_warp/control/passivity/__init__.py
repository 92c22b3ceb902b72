"""Passivity-based interaction controller with torque and observer tanks (paper "Interactive control").

* :mod:`.gains`           gain sets (configs/controller.yaml) and tanks (configs/tanks.yaml), joint groups
* :mod:`.conditions`      equ:con1–equ:con3, k_g > ζ, our P_r > 0 and the tank conditions, checked before any start
* :mod:`.tanks`           α, β, γ, λ and the tank rates (numpy)
* :mod:`.controller_np`   single instance, numpy float64: the hardware path
* :mod:`.controller_warp` N worlds, Warp float32, newton ``ControllerBase``-shaped, graph-capturable
* :mod:`.sea1d`           the paper's single-joint SEA study (``python -m atp_warp.control.passivity.sea1d``)
* :mod:`.sea1d_warp`      the same plant batched (randomised passivity tests)

Warp is imported only by the two ``*_warp`` modules. docs/passivity.md explains the deviations from the paper.
"""

from .conditions import evaluate as evaluate_conditions, require as require_conditions, require_tanks
from .controller_np import Command, PassivityControllerNP, Sensors
from .gains import Gains, Tank, TankParams, load_gains, load_tanks

__all__ = ["Command", "Gains", "PassivityControllerNP", "Sensors", "Tank", "TankParams", "evaluate_conditions",
           "load_gains", "load_tanks", "require_conditions", "require_tanks"]
