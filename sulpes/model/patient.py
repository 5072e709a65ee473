"""The patient: an impaired arm that pulls (weakly) towards the desired trajectory.

SPEC eq. (5) with the case-2 extras of §10::

    τ_p = k_p(t) [ K_p (θ_d − θ_l) + B_p (θ̇_d − θ̇_l) ] + τ_tremor(t)

The patient torque is physical, so it uses the true link state.  ``k_p(t)`` ∈ [0, 1] is the
patient's activity level: any callable ``t -> float`` works; :class:`ConstantActivity` and
:class:`PiecewiseLinearActivity` (with :func:`case2_activity`) are provided.

Patients who act (docs/patients.md): :class:`PatientModel` adds to (5), which stays the default
and is still evaluated inside the plant's RK4 stage, the laws of a patient who moves the arm
themself — :class:`Voluntary` effort (a fraction ``ability`` of the torque their intended
motion needs), :class:`Slacking` (effort that falls while the robot carries the arm),
:class:`Fatigue` (the three-compartment model of Xia & Frey Law 2008) and
:class:`Spasticity` (a velocity-dependent stretch reflex with a catch).  Each law is one
compiled function over plain arrays (:func:`voluntary_law`, :func:`slacking_step`,
:func:`fatigue_step`, :func:`spasticity_law` / :func:`spasticity_step`); a
:class:`PatientStage` holds the patient's true state and adds the torque at every RK4 stage
through the loop's link-torque channel.  Controllers never see any of it.

The paper's patient is :mod:`sulpes.model.patient_paper`, the acting patient's laws and parameters
:mod:`sulpes.model.patient_acting`, its stage in the loop and its config table
:mod:`sulpes.model.patient_stage`; this module exports all of them.
"""

from __future__ import annotations

from sulpes.model.patient_acting import (
    PATIENT_MODELS,
    Fatigue,
    PatientModel,
    Slacking,
    Spasticity,
    Voluntary,
    fatigue_step,
    patient_stage_kernel,
    slacking_step,
    spasticity_law,
    spasticity_step,
    voluntary_law,
)
from sulpes.model.patient_paper import (
    ConstantActivity,
    Patient,
    PiecewiseLinearActivity,
    SinusoidalTremor,
    case2_activity,
    case2_tremor,
    patient_law,
)
from sulpes.model.patient_stage import (
    PATIENT_LAW_KEYS,
    PatientStage,
    half_grid,
    half_grid_times,
    intended_torque,
    patient_model_from_table,
    patient_stage,
    schedule_on,
)

__all__ = [
    "patient_law",
    "voluntary_law",
    "slacking_step",
    "fatigue_step",
    "spasticity_law",
    "spasticity_step",
    "ConstantActivity",
    "Patient",
    "PatientModel",
    "PatientStage",
    "PiecewiseLinearActivity",
    "SinusoidalTremor",
    "Voluntary",
    "Slacking",
    "Fatigue",
    "Spasticity",
    "PATIENT_MODELS",
    "case2_activity",
    "case2_tremor",
    "intended_torque",
    "patient_model_from_table",
    "patient_stage",
    "schedule_on",
    # also importable from here as before
    "PATIENT_LAW_KEYS",
    "half_grid",
    "half_grid_times",
    "patient_stage_kernel",
]
