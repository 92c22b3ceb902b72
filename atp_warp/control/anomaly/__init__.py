"""Anomaly score s = f_a(q, q̇, θ, θ̇, τ_e) (paper eq. anomaly_score): data, diffusion model, training.

* :mod:`.sim`    batched Warp exo + wearer-in-the-cuffs simulation in transparent mode (τ_d = 0), 1 kHz
* :mod:`.data`   normal recordings (synthetic motion library through the kinematic map) and the physically
                 generated anomalies: collision (obstacle + the wearer's abrupt reversal), singularity approach
* :mod:`.model`  the DDPM window + pose denoisers, the fixed-draw denoising-error score, TorchScript export,
                 the CPU runtime :class:`~.model.AnomalyScorer` (``score_and_grad(window) -> (s, ∂s/∂τ_e [5])``)
* :mod:`.train`  ``python -m atp_warp.control.anomaly.train --out DIR``: trains f_a and the intention predictor
                 (:mod:`atp_warp.control.intention`), reports AUROC / RMSE as JSON

Torch and Warp are imported only by the submodules that need them.
"""

__all__ = ["AnomalyScorer", "FeatureWindow"]


def __getattr__(name):
    if name in __all__:
        from . import model

        return getattr(model, name)
    raise AttributeError(name)
