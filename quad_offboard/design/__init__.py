"""Design maths: linear plants, interactor, high-frequency gain, nominal gains (eq. 17-27, 47-59)."""

from quad_offboard.design.lds import lds_decomposition, lds_signs, ldu_decomposition, leading_principal_minors
from quad_offboard.design.nominal import (
    DesignError,
    NominalDesign,
    high_frequency_gain,
    interactor_degrees,
    k0_matrix,
    modified_interactor,
    nominal_design,
)
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant

__all__ = [
    "DesignError", "LinearPlant", "NominalDesign", "high_frequency_gain", "interactor_degrees",
    "k0_matrix", "lds_decomposition", "lds_signs", "ldu_decomposition", "leading_principal_minors",
    "modified_interactor", "nominal_design", "quadrotor_plant", "rate_plant",
]
