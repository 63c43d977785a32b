"""The tracker's individual steps, in one namespace: crop, downsample, predict, register,
extract (and the helpers around them).

:class:`~palletrack.tracking.PalletTracker` chains them; they are public for those who need
one of them alone (offline analysis, another registration back end, another motion model).
All take explicit arguments and return arrays or small dataclasses; none prints. Each lives
in the module of its job, re-exported here:

- :mod:`.inputs`: :func:`as_points`, :func:`finite_points`, :func:`check_state`,
  :class:`MalformedInput`;
- :mod:`.sampling`: :func:`crop`, :func:`downsample`, :func:`sample_crop`, :class:`DenoiseParams`;
- :mod:`.prediction`: :func:`predict`, :func:`predict_pallet`;
- :mod:`.reference`: :class:`Reference`, :func:`build_reference`;
- :mod:`.registration`: :class:`RegistrationParams`, :class:`Registration`, :func:`register`
  (back ends in :mod:`.registration.constrained` and :mod:`.registration.gicp`);
- :mod:`.extract`: :class:`PalletMotion`, :func:`pallet_motion`, :func:`extract`;
- :mod:`.observability`: :data:`DOF_NAMES`, :func:`geometric_information`
  (:func:`adjoint` lives in :mod:`palletrack.kinematics.se3`).

Frames (see :mod:`palletrack.kinematics.se3`): ``C0`` the camera optical frame at ``start``,
``Ct`` (or ``C``) the current frame's; ``P0`` the pallet frame at ``start`` (top-surface
centre, x along the tines, z up). The reference is stored in P0 coordinates, the pallet's
*material* coordinates: a point of the pallet keeps its P0 coordinates wherever the pallet
goes. Registration estimates the pallet pose ``T_Ct_P``; the *correction*
``T_C_correction = T_Ct_P @ inv(T_Ct_P_predicted)`` is its motion away from the prediction.
"""

from __future__ import annotations

from ..kinematics.se3 import adjoint
from .extract import PalletMotion, extract, pallet_motion
from .inputs import MalformedInput, MalformedInputType, as_points, check_state, finite_points
from .observability import DOF_NAMES, geometric_information, point_to_plane_jacobian
from .prediction import predict, predict_pallet
from .reference import Reference, build_reference
from .registration import REGISTRATION_TYPES, Registration, RegistrationParams, register
from .sampling import DenoiseParams, crop, downsample, sample_crop, sample_crop_with_share

__all__ = [
    "REGISTRATION_TYPES",
    "DOF_NAMES",
    "MalformedInput",
    "MalformedInputType",
    "as_points",
    "check_state",
    "finite_points",
    "crop",
    "downsample",
    "DenoiseParams",
    "sample_crop",
    "sample_crop_with_share",
    "predict",
    "predict_pallet",
    "RegistrationParams",
    "Reference",
    "Registration",
    "build_reference",
    "register",
    "PalletMotion",
    "pallet_motion",
    "extract",
    "adjoint",
    "geometric_information",
    "point_to_plane_jacobian",
]
