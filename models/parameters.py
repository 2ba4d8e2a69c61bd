"""Every physical and numerical parameter, with its unit, range and source.

This table is the single source of truth: scenario files are checked
against it (``master.scenario``), the models read their values from the
resolved mapping it produces, and ``docs/assumptions.md`` lists the entries
whose source is not the paper.  ``paper`` in a source means Zeng et al.
(2015); the reference list for the other sources is in docs/assumptions.md.
"""
from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from typing import Any

from .irregularity import SOURCES as TRACK_SOURCES
from .signals import hermite_error, hermite_step

GROUND_SOURCES = ("seismic_y", "seismic_z")
SOURCES = TRACK_SOURCES + GROUND_SOURCES  # the six independent processes

SAMPLER_ERROR = 0.01  # largest interpolation error of the MCM sampler at the shortest wave
G = 9.81  # m/s^2, standard gravity used for weights and for DBGA in g


@dataclass(frozen=True)
class Param:
    value: Any
    unit: str
    doc: str
    source: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    infinite: bool = False  # +inf is a valid value (a limit, e.g. uniform ground motion)


P = Param

_CAR_KEYS = ("carbody_mass", "bogie_mass", "wheelset_mass", "axle_load", "carbody_Ix",
             "carbody_Iy", "carbody_Iz", "bogie_Ix", "bogie_Iy", "bogie_Iz", "wheelset_Ix",
             "wheelset_Iz", "ksx", "ksy", "ksz", "csx", "csy", "csz", "kpx", "kpy", "kpz",
             "cpx", "cpy", "cpz", "Lc", "Lt", "b0", "b1", "b2", "b3", "b4", "h1", "h2", "h3",
             "f11", "f22")


def _car(values: dict, label: str) -> dict:
    """Table 1 columns for one car type; values maps key -> (value, source)."""
    units = dict(carbody_mass="kg", bogie_mass="kg", wheelset_mass="kg", axle_load="kg",
                 carbody_Ix="kg m^2", carbody_Iy="kg m^2", carbody_Iz="kg m^2",
                 bogie_Ix="kg m^2", bogie_Iy="kg m^2", bogie_Iz="kg m^2",
                 wheelset_Ix="kg m^2", wheelset_Iz="kg m^2", ksx="N/m", ksy="N/m",
                 ksz="N/m", csx="N s/m", csy="N s/m", csz="N s/m", kpx="N/m", kpy="N/m",
                 kpz="N/m", cpx="N s/m", cpy="N s/m", cpz="N s/m", Lc="m", Lt="m",
                 b0="m", b1="m", b2="m", b3="m", b4="m", h1="m", h2="m", h3="m",
                 f11="N", f22="N")
    docs = dict(
        carbody_mass="carbody mass", bogie_mass="bogie (frame) mass",
        wheelset_mass="wheelset mass", axle_load="axle load as a mass (car mass / 4)",
        carbody_Ix="carbody roll inertia", carbody_Iy="carbody pitch inertia",
        carbody_Iz="carbody yaw inertia", bogie_Ix="bogie roll inertia",
        bogie_Iy="bogie pitch inertia", bogie_Iz="bogie yaw inertia",
        wheelset_Ix="wheelset roll inertia", wheelset_Iz="wheelset yaw inertia",
        ksx="secondary longitudinal stiffness per side",
        ksy="secondary lateral stiffness per side",
        ksz="secondary vertical stiffness per side",
        csx="secondary longitudinal (yaw) damping per side",
        csy="secondary lateral damping per side", csz="secondary vertical damping per side",
        kpx="primary longitudinal stiffness per axle box",
        kpy="primary lateral stiffness per axle box",
        kpz="primary vertical stiffness per axle box",
        cpx="primary longitudinal damping per axle box",
        cpy="primary lateral damping per axle box",
        cpz="primary vertical damping per axle box",
        Lc="half distance between bogie centres", Lt="half bogie wheelbase",
        b0="half lateral distance between wheel-rail contact points",
        b1="half lateral distance of primary longitudinal springs",
        b2="half lateral distance of primary vertical springs",
        b3="half lateral distance of secondary longitudinal springs",
        b4="half lateral distance of secondary vertical springs",
        h1="carbody centre of gravity above the secondary suspension",
        h2="secondary suspension above the bogie centre of gravity",
        h3="bogie centre of gravity above the wheelset axis",
        f11="Kalker longitudinal creep coefficient per wheel",
        f22="Kalker lateral creep coefficient per wheel")
    out = {}
    for key in _CAR_KEYS:
        value, source = values[key]
        lo = None if key.startswith("h") else 0.0
        out[key] = P(value, units[key], f"{label}: {docs[key]}", source, lo=lo)
    return out


_T1 = "paper Table 1"
TRAILER = _car(dict(
    carbody_mass=(4.40e4, _T1), bogie_mass=(2.40e3, _T1), wheelset_mass=(2.40e3, _T1),
    axle_load=(1.46e4, _T1), carbody_Ix=(1.00e5, _T1), carbody_Iy=(2.70e6, "A1"),
    carbody_Iz=(2.70e6, "A1"), bogie_Ix=(1.80e3, _T1), bogie_Iy=(2.20e3, _T1),
    bogie_Iz=(2.20e3, _T1), wheelset_Ix=(1.10e3, _T1), wheelset_Iz=(1.10e3, _T1),
    ksx=(2.00e5, "A2"), ksy=(2.80e5, _T1), ksz=(3.00e5, _T1), csx=(6.00e5, "A2"),
    csy=(2.50e4, _T1), csz=(5.00e4, _T1), kpx=(1.50e7, "A2"), kpy=(5.00e6, _T1),
    kpz=(0.70e6, _T1), cpx=(0.0, "A2"), cpy=(0.0, _T1), cpz=(4.00e4, _T1),
    Lc=(8.6875, _T1), Lt=(1.25, _T1), b0=(0.748, _T1), b1=(0.95, _T1), b2=(1.00, _T1),
    b3=(0.95, _T1), b4=(1.00, _T1), h1=(1.14, _T1), h2=(-0.14, _T1), h3=(0.24, _T1),
    f11=(1.15e7, "A5"), f22=(1.04e7, "A5")), "trailer car")
MOTOR = _car(dict(
    carbody_mass=(4.80e4, _T1), bogie_mass=(3.20e3, _T1), wheelset_mass=(2.40e3, _T1),
    axle_load=(1.60e4, _T1), carbody_Ix=(1.15e5, _T1), carbody_Iy=(2.70e6, "A1"),
    carbody_Iz=(2.70e6, "A1"), bogie_Ix=(3.20e3, _T1), bogie_Iy=(7.20e3, _T1),
    bogie_Iz=(6.80e3, _T1), wheelset_Ix=(1.20e3, _T1), wheelset_Iz=(1.20e3, _T1),
    ksx=(2.00e5, "A2"), ksy=(2.40e5, _T1), ksz=(4.00e5, _T1), csx=(6.00e5, "A2"),
    csy=(3.00e4, _T1), csz=(4.00e4, _T1), kpx=(1.50e7, "A2"), kpy=(3.00e6, _T1),
    kpz=(1.00e6, _T1), cpx=(0.0, "A2"), cpy=(0.0, _T1), cpz=(3.00e4, _T1),
    Lc=(8.6875, _T1), Lt=(1.25, _T1), b0=(0.748, _T1), b1=(0.95, _T1), b2=(1.00, _T1),
    b3=(0.95, _T1), b4=(1.00, _T1), h1=(1.00, _T1), h2=(0.10, _T1), h3=(0.14, _T1),
    f11=(1.22e7, "A5"), f22=(1.10e7, "A5")), "motor car")

DEFAULTS: dict[str, dict[str, Param]] = {
    "train": {
        "vehicle_model": P("ice3_23dof", "-", "vehicle unit variant", "docs/architecture.md",
                           choices=("ice3_23dof", "ice3_5dof")),
        "n_trailers": P(6, "-", "number of trailer cars N_v between the two motor cars",
                        "paper 7.1 (ICE3: 2 motor + 6 trailer)", lo=0, hi=30),
        "n_motor_cars": P(2, "-", "motor cars: 2 = one at each end, 1 = rear only",
                          "paper 2.1", lo=1, hi=2),
        "speed_kmh": P(300.0, "km/h", "constant train speed", "paper 7.2", lo=1.0, hi=600.0),
        "axle_gap": P(4.90, "m", "distance between the adjacent axles of two coupled cars",
                      "A3", lo=0.0),
        "front_gap": P(10.0, "m", "distance from the front axle to the bridge at t = 0",
                       "A4", lo=0.0),
        "rear_gap": P(10.0, "m", "distance from the bridge end to the rear axle at the end",
                      "A4", lo=0.0),
    },
    "trailer": TRAILER,
    "motor": MOTOR,
    "wheel_rail": {
        "conicity": P(0.05, "-", "wheel tread slope / equivalent conicity lambda", "A6",
                      lo=0.0, hi=0.5),
        "wheel_radius": P(0.46, "m", "nominal rolling radius r0", "A6", lo=0.1),
        "longitudinal_creep": P(True, "-", "include the f11 yaw creep (hunting) terms",
                                "A5"),
    },
    "rail": {
        "E": P(2.06e11, "N/m^2", "Young's modulus of rail", "paper Table 2", lo=0.0),
        "Iy": P(3.217e-5, "m^4", "rail second moment, vertical bending", "paper Table 2",
                lo=0.0),
        "Iz": P(5.24e-6, "m^4", "rail second moment, lateral bending", "paper Table 2",
                lo=0.0),
        "mass": P(60.64, "kg/m", "rail mass per unit length", "paper Table 2", lo=0.0),
        "GJ": P(1.66e5, "N m^2", "rail torsional rigidity (G = 7.9e10, J = 2.104e-6)", "A7",
                lo=0.0),
        "rho_ip": P(0.294, "kg m", "rail polar mass moment per length", "A7", lo=0.0),
        "half_spacing": P(0.75, "m", "lateral offset of each rail centre from the axis",
                          "A7", lo=0.0),
        "height": P(0.22, "m", "rail centroid above the slab centroid", "A7", lo=0.0),
    },
    "fastener": {
        "spacing": P(0.625, "m", "fastener spacing = rail/slab/girder element length",
                     "paper 7.1", lo=0.1, hi=2.0),
        "ky": P(3.0e7, "N/m", "lateral stiffness of one fastener", "paper Table 2", lo=0.0),
        "kz": P(5.0e7, "N/m", "vertical stiffness of one fastener", "paper Table 2", lo=0.0),
        "cy": P(5.0e4, "N s/m", "lateral damping of one fastener", "paper Table 2", lo=0.0),
        "cz": P(6.0e4, "N s/m", "vertical damping of one fastener", "paper Table 2", lo=0.0),
        "k_roll": P(5.0e5, "N m/rad", "torsional restraint of the rail by one fastener",
                    "A7", lo=0.0),
    },
    "slab": {
        "E": P(3.6e10, "N/m^2", "Young's modulus of slab", "paper Table 2", lo=0.0),
        "Iy": P(1.4e-3, "m^4", "slab second moment, vertical bending", "paper Table 2",
                lo=0.0),
        "Iz": P(0.219, "m^4", "slab second moment, lateral bending", "paper Table 2",
                lo=0.0),
        "mass": P(1.2e3, "kg/m", "slab mass per unit length", "paper Table 2", lo=0.0),
        "width": P(2.40, "m", "slab width (sets torsional properties)", "A8", lo=0.0),
        "thickness": P(0.19, "m", "slab thickness", "A8", lo=0.0),
        "height": P(1.285, "m", "slab centroid above the girder centroid", "A8", lo=0.0),
    },
    "ca_layer": {
        "ky": P(1.5e9, "N/m^2", "lateral CA-layer stiffness per unit length",
                "paper Table 2", lo=0.0),
        "kz": P(1.5e9, "N/m^2", "vertical CA-layer stiffness per unit length",
                "paper Table 2", lo=0.0),
        "cy": P(1.3e5, "N s/m^2", "lateral CA-layer damping per unit length", "A9",
                lo=0.0),
        "cz": P(1.3e5, "N s/m^2", "vertical CA-layer damping per unit length", "A9",
                lo=0.0),
    },
    "approach": {
        "kz": P(6.0e8, "N/m^2", "vertical support of the slab on the subgrade, per length",
                "A10", lo=0.0),
        "ky": P(6.0e8, "N/m^2", "lateral support of the slab on the subgrade, per length",
                "A10", lo=0.0),
        "cz": P(1.0e5, "N s/m^2", "vertical support damping per length", "A10", lo=0.0),
        "cy": P(1.0e5, "N s/m^2", "lateral support damping per length", "A10", lo=0.0),
        "margin": P(20.0, "m", "extra subgrade track beyond the train at each end", "A4",
                    lo=0.0),
    },
    "bridge": {
        "n_spans": P(15, "-", "number of simply supported spans", "paper 7.1", lo=2, hi=100),
        "span": P(32.0, "m", "span length (bearing to bearing)", "paper 7.1", lo=5.0,
                  hi=200.0),
        "pier_height": P(22.0, "m", "pier height", "paper 7.1", lo=1.0, hi=150.0),
        "pier_element": P(1.0, "m", "pier element length", "paper 7.1", lo=0.1, hi=10.0),
        "report_span": P(0, "-", "span whose midpoint/right end/right pier are reported; "
                         "0 = the middle span (8 of 15)", "paper 7.2", lo=0),
    },
    "girder": {
        "E": P(3.45e10, "N/m^2", "Young's modulus of girder", "paper Table 2", lo=0.0),
        "Iy": P(12.744, "m^4", "girder second moment, vertical bending", "paper Table 2",
                lo=0.0),
        "Iz": P(96.435, "m^4", "girder second moment, lateral bending", "paper Table 2",
                lo=0.0),
        "mass": P(2.972e4, "kg/m", "girder mass per unit length", "paper Table 2", lo=0.0),
        "GJ": P(3.6e11, "N m^2", "girder torsional rigidity (G = 1.44e10, J = 25)",
                "A11", lo=0.0),
        "rho_ip": P(2.9e5, "kg m", "girder polar mass moment per length", "A11", lo=0.0),
        "bearing_offset": P(2.0, "m", "girder centroid above the bearings", "A11", lo=0.0),
    },
    "pier": {
        "E": P(3.45e10, "N/m^2", "Young's modulus of pier", "paper Table 2", lo=0.0),
        "I": P(73.23, "m^4", "pier second moment, lateral bending (about x)",
               "paper Table 2", lo=0.0),
        "mass": P(5.2e4, "kg/m", "pier mass per unit length", "paper Table 2", lo=0.0),
        "area": P(20.8, "m^2", "pier cross-section area (mass / 2500 kg/m^3)", "A12",
                  lo=0.0),
    },
    "bearing": {
        "ky": P(6.0e8, "N/m", "lateral stiffness per girder end", "paper Table 2", lo=0.0),
        "kz": P(6.0e9, "N/m", "vertical stiffness per girder end", "paper Table 2", lo=0.0),
        "krx": P(3.0e10, "N m/rad", "rotational (about x) stiffness per girder end", "A13",
                 lo=0.0),
        "cy": P(0.0, "N s/m", "lateral damping per girder end", "A13", lo=0.0),
        "cz": P(0.0, "N s/m", "vertical damping per girder end", "A13", lo=0.0),
        "crx": P(0.0, "N m s/rad", "rotational damping per girder end", "A13", lo=0.0),
    },
    "damping": {
        "ratio": P(0.05, "-", "Rayleigh damping ratio of girders and piers", "A14",
                   lo=0.0, hi=0.5),
        "f1": P(5.58, "Hz", "first Rayleigh anchor frequency", "paper Table 2 (A14)",
                lo=0.0),
        "f2": P(13.26, "Hz", "second Rayleigh anchor frequency", "paper Table 2 (A14)",
                lo=0.0),
    },
    "irregularity": {
        "enabled": P(True, "-", "include the four track irregularities", "paper 7.1"),
        "grade": P("low", "-", "German high-speed spectrum: low or high interference",
                   "A15", choices=("low", "high")),
        "wavenumber_min": P(0.004, "1/m", "lowest spatial frequency (Omega / 2 pi)",
                            "paper 7.1", lo=1e-5),
        "wavenumber_max": P(1.0, "1/m", "highest spatial frequency (Omega / 2 pi)",
                            "paper 7.1", lo=1e-4),
        "fade_in": P(0.1, "s", "the irregularities fade in over this time from the start "
                     "(a C2-smooth quintic window)", "A21", lo=0.0),
    },
    "seismic": {
        "enabled": P(True, "-", "include the lateral and vertical ground motion",
                     "paper 7.1"),
        "dbga": P(0.15, "g", "design basic ground acceleration (peak)", "paper 7.1",
                  lo=0.0, hi=2.0),
        "omega_g": P(17.95, "rad/s", "Clough-Penzien ground frequency", "A16", lo=0.0),
        "zeta_g": P(0.72, "-", "Clough-Penzien ground damping ratio", "A16", lo=0.0),
        "omega_f": P(1.795, "rad/s", "Clough-Penzien filter frequency", "A16", lo=0.0),
        "zeta_f": P(0.72, "-", "Clough-Penzien filter damping ratio", "A16", lo=0.0),
        "peak_factor": P(2.5, "-", "peak factor relating DBGA to the stationary RMS", "A16",
                         lo=1.0),
        "vertical_ratio": P(0.65, "-", "vertical / lateral peak ground acceleration",
                            "A16", lo=0.0, hi=2.0),
        "t_b": P(0.8, "s", "start of the stationary main shock", "paper 7.1", lo=0.0),
        "t_c": P(7.0, "s", "end of the stationary main shock", "paper 7.1", lo=0.0),
        "t_d": P(8.41, "s", "duration of the earthquake", "paper 7.1", lo=0.0),
        "decay": P(0.35, "1/s", "exponential decay constant of g(t) after t_c", "A17",
                   lo=0.0),
        "f_max": P(40.0, "Hz", "highest ground-motion frequency", "paper 7.1", lo=0.1),
        "formulation": P("consistent", "-", "where the effective earthquake forces -M iota "
                         "a_g act: 'paper' on girders and piers only (Eqs. 19-21), "
                         "'consistent' on every mass (train, rails, slab, approach track, "
                         "girders, piers)", "A24", choices=("paper", "consistent")),
        "apparent_velocity": P(math.inf, "m/s", "apparent velocity of the ground motion "
                               "along the bridge: support k moves with a delay x_k / c "
                               "(wave passage, multi-support excitation); inf = uniform "
                               "ground motion", "A26", infinite=True),
    },
    "solver": {
        "integrator": P("newmark", "-", "Newmark average acceleration or Wilson-theta",
                        "paper 1 (Wilson-theta) / docs/verification.md", choices=("newmark", "wilson")),
        "theta": P(1.4, "-", "Wilson theta (unconditionally stable for theta >= 1.37: "
                   "Bathe and Wilson 1976, Numerical Methods in Finite Element Analysis; "
                   "Bathe 1996, Finite Element Procedures)", "paper", lo=1.37, hi=2.0),
        "dt": P(1.0e-3, "s", "integration time step", "A18 (convergence study)",
                lo=1e-6, hi=0.05),
        "structure": P("modal", "-", "structure model: full FE, or its modes plus residual "
                       "contact coordinates (models/reduced.py)", "A20",
                       choices=("full", "modal")),
        "modal_cutoff": P(100.0, "Hz", "highest retained structure mode (modal model)", "A20",
                          lo=1.0),
        "residual_band": P(8.0, "m", "reach of the residual flexibility between contacts",
                           "A20", lo=0.5),
        "residual_order": P(1, "-", "residual shapes per contact row (1 static; 2 + damping "
                            "Krylov; 3 + mass Krylov)", "A20", lo=1, hi=3),
    },
    "pem": {
        "n_irregularity": P(200, "-", "spatial frequencies per irregularity source",
                            "paper 7.2", lo=1, hi=5000),
        "n_seismic": P(200, "-", "frequencies per seismic source", "paper 7.2", lo=1,
                       hi=5000),
        "combine": P("independent", "-", "independent sources or the paper's Eq. 28 sum",
                     "docs/architecture.md, PEM", choices=("independent", "paper")),
        "grid": P("adaptive", "-", "irregularity bins in Omega: placed by the resonances "
                  "the track excites (the bridge's modes, the cars' modes on rigid track, "
                  "the wheelset on the track, mapped by the speed) plus a log background "
                  "(adaptive), or log or linear spacing", "A19",
                  choices=("adaptive", "log", "linear")),
        "seismic_grid": P("linear", "-", "seismic frequency bins: evenly spaced over "
                          "0 .. f_max, or placed by the response of the modes the ground "
                          "excites plus a background (half the ground PSD, half even)", "A25",
                          choices=("linear", "adaptive")),
        "sources": P(SOURCES, "-", "sources to include", "docs/architecture.md, PEM"),
        "kappa": P(3.0, "-", "kappa of Eq. 30", "paper 7.2", lo=0.0),
    },
    "mcm": {
        # at most a million: a variance's sampling error is then 0.14 %, and
        # at the paper case's 2.5-4.8 s per sample a month on 2 cores; the
        # plan's batches themselves would take minutes to list beyond it
        "n_samples": P(1500, "-", "number of Monte Carlo samples", "paper 7.2", lo=1,
                       hi=1_000_000),
        "seed": P(20150511, "-", "root seed of the sample generator", "-", lo=0),
        "sampler": P("spectral", "-", "how the samples are drawn: from each PSD on its own "
                     "fine set of harmonics, evaluated by FFT on the grids below "
                     "(spectral; independent of the PEM's bins, so MCM checks the PEM's "
                     "answer), or with random phases on the PEM's own bins (pem_bins; "
                     "checks only the PEM's arithmetic)",
                     "A27 (Shinozuka and Deodatis 1991, Appl. Mech. Rev. 44(4); Chen and "
                     "Zhai 1999, the paper's MCM)",
                     choices=("spectral", "pem_bins")),
        "harmonics": P(4096, "-", "least number of harmonics of a sample over each source's "
                       "band (its frequency step at most the band over this number; the "
                       "record's period is also longer than the axles' path or the run)",
                       "A27 (Shinozuka and Deodatis 1991)", lo=16,
                       hi=2**22),
        "track_step": P(0.1, "m", "grid step of the track samples along the track (cubic "
                        "Hermite between grid points: error at most (Omega h)^4 / 384 of "
                        "the shortest wave's amplitude, 4.1e-4 at 1 m)",
                        "A27", lo=1e-4,
                        hi=0.5),
        "ground_step": P(0.0025, "s", "time step of the ground-motion samples (the same "
                         "bound at f_max: 4.1e-4 at 40 Hz)",
                         "A27", lo=1e-5,
                         hi=0.05),
    },
    "run": {
        "lanes": P(201, "-", "realizations advanced together in one batch (the first "
                   "also carries the mean lane); about 200 keeps the per-step fixed work "
                   "near 20 % of a paper-case batch, 2.1 GB peak per process",
                   "docs/performance.md", lo=1, hi=100000),
        "output_every": P(10, "-", "store every n-th time step (a multiple of "
                          "cosim.step / solver.dt)", "-", lo=1),
        "dask": P("", "-", "address of a running Dask scheduler (tcp://host:8786) to run "
                  "the batches on; empty: the local process pool.  The --dask option "
                  "overrides it; it is not part of the run's identity (resume works "
                  "across local and cluster runs)", "docs/distributed.md"),
        "run_in": P(0.5, "s", "run-in after the irregularity fade-in before the analysis "
                    "window opens (statistics from fade_in + run_in; models/analysis.py)",
                    "A22", lo=0.0),
    },
    "safety": {
        "derailment_coefficient": P(0.8, "-", "limit of the derailment coefficient Q/P "
                                    "(lateral / vertical wheel force), checked as Q - mu P "
                                    "> 0 on either side", "A23 (TB 10621-2014; EN 14363 "
                                    "Y/Q 0.8)", lo=0.0),
        "wheel_load_reduction": P(0.6, "-", "limit of the wheel-load reduction rate "
                                  "(P0 - P) / P0", "A23 (TB 10621-2014; GB 5599-85)",
                                  lo=0.0),
        "lateral_force_alpha": P(1.0, "-", "alpha of Prud'homme's limit on the wheelset "
                                 "lateral force, alpha (10 kN + P0 / 3), P0 the static "
                                 "axle load", "A23 (Prud'homme 1970; EN 14363 with "
                                 "alpha = 1)", lo=0.0),
        "carbody_vertical_acc": P(1.3, "m/s^2", "limit of the carbody vertical "
                                  "acceleration (0.13 g)", "A23 (TB 10621-2014)", lo=0.0),
        "carbody_lateral_acc": P(1.0, "m/s^2", "limit of the carbody lateral acceleration "
                                 "(0.10 g)", "A23 (TB 10621-2014)", lo=0.0),
        "first_passage": P("vanmarcke", "-", "first-passage model of the exceedance "
                           "probability: Vanmarcke (1975) or Poisson up-crossings",
                           "A23", choices=("vanmarcke", "poisson")),
        "output_every": P(0, "-", "keep the pseudo responses of the criteria's channels "
                          "every n-th solver step for the Gaussian-sampling estimate (a "
                          "crest between kept instants is missed); 0: as often as MCM's "
                          "extremes, every solver step (monolithic) or communication step "
                          "(co-simulation).  About 4 bytes per lane, channel and kept "
                          "instant of the window in the results file", "docs/results.md",
                          lo=0),
    },
    "cosim": {
        "step": P(1.0e-3, "s", "communication step", "coupling study", lo=1e-6, hi=0.05),
        "ordering": P("gauss-seidel", "-", "Gauss-Seidel (structure, then vehicle) or "
                      "Jacobi stepping", "coupling study (docs/coupling.md)",
                      choices=("gauss-seidel", "jacobi")),
        "vehicle_fmu": P("", "-", "a vehicle FMU file to use instead of the built-in "
                         "train.vehicle_model (relative to the scenario file; checked "
                         "against docs/vehicle_interface.md); empty: the built-in one",
                         "docs/vehicle_interface.md"),
    },
}


class ParameterError(ValueError):
    """A bad parameter, reported as one line naming the key (exit code 2)."""


def _u(spec: Param) -> str:
    return "" if spec.unit == "-" else f" {spec.unit}"


def _check_value(where: str, spec: Param, value):
    default = spec.value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{where} must be an integer, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where} must be a number ({spec.unit}), got {value!r}")
        value = float(value)
        if not math.isfinite(value) and not (spec.infinite and value == math.inf):
            allowed = "a number or inf" if spec.infinite else "a finite number"
            raise ParameterError(f"{where} must be {allowed} ({spec.unit}), got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ParameterError(f"{where} must be a string, got {value!r}")
        _printable(where, value)
    elif isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"{where} must be a list of strings, got {value!r}")
        for v in value:
            _printable(where, v)
        value = tuple(value)
    if spec.choices is not None and value not in spec.choices:
        raise ParameterError(f"{where} = {value!r} is not one of {', '.join(spec.choices)}")
    if spec.lo is not None and value < spec.lo:
        raise ParameterError(f"{where} = {value} is below the minimum {spec.lo}{_u(spec)}")
    if spec.hi is not None and value > spec.hi:
        raise ParameterError(f"{where} = {value} is above the maximum {spec.hi}{_u(spec)}")
    return value


def _printable(where: str, value: str) -> None:
    """Strings travel into the units (their scenario parameter) and file
    names: any Unicode is fine, control characters (NUL, newline, escape
    sequences) are not."""
    bad = next((c for c in value if ord(c) < 32 or 127 <= ord(c) < 160), None)
    if bad is not None:
        raise ParameterError(f"{where} contains the control character {bad!r} "
                             f"(at {value.index(bad)}); strings may hold any printable "
                             "text")


def resolve(overrides: dict) -> dict:
    """Defaults overridden by ``overrides`` ({section: {key: value}}), checked."""
    p = defaults()
    for section, table in overrides.items():
        if section not in DEFAULTS:
            raise ParameterError(f"unknown section [{section}]; known: "
                                f"{', '.join(DEFAULTS)}")
        if not isinstance(table, dict):
            raise ParameterError(f"[{section}] must be a table of keys")
        for key, value in table.items():
            where = f"{section}.{key}"
            if key not in DEFAULTS[section]:
                raise ParameterError(f"unknown key {where}")
            p[section][key] = _check_value(where, DEFAULTS[section][key], value)
    _cross_checks(p)
    return p


def _cross_checks(p: dict) -> None:
    s = p["seismic"]
    if not s["t_b"] <= s["t_c"] <= s["t_d"]:
        raise ParameterError("seismic.t_b <= seismic.t_c <= seismic.t_d must hold, got "
                            f"{s['t_b']}, {s['t_c']}, {s['t_d']}")
    if not s["apparent_velocity"] > 0:
        raise ParameterError("seismic.apparent_velocity must be positive (m/s; inf = "
                            f"uniform ground motion), got {s['apparent_velocity']}")
    if math.isfinite(s["apparent_velocity"]) and s["formulation"] != "consistent":
        raise ParameterError("seismic.apparent_velocity (wave passage) needs "
                            "seismic.formulation = \"consistent\": the paper's seismic "
                            "loads (its Eqs. 19-21) are for uniform ground motion")
    ir = p["irregularity"]
    if ir["wavenumber_min"] >= ir["wavenumber_max"]:
        raise ParameterError("irregularity.wavenumber_min must be below wavenumber_max")
    mc = p["mcm"]
    if mc["sampler"] == "spectral":
        for key, unit, band, top, top_unit in (
                ("track_step", "m", "irregularity.wavenumber_max", ir["wavenumber_max"], "1/m"),
                ("ground_step", "s", "seismic.f_max", s["f_max"], "Hz")):
            k_max = 2 * math.pi * top
            if hermite_error(k_max, mc[key]) > SAMPLER_ERROR:
                # a cross-key limit: the line names both keys, either may be the wrong one
                raise ParameterError(
                    f"mcm.{key} = {mc[key]:g} {unit} is too coarse for {band} = {top:g} "
                    f"{top_unit}: cubic Hermite interpolation of the band's shortest wave "
                    f"needs mcm.{key} <= {hermite_step(k_max, SAMPLER_ERROR):.3g} {unit} "
                    f"(at most {SAMPLER_ERROR:.0%} off)")
    if not p["pem"]["sources"]:
        raise ParameterError(f"pem.sources is empty; list at least one of "
                             f"{', '.join(SOURCES)}")
    bad = [x for x in p["pem"]["sources"] if x not in SOURCES]
    if bad:
        raise ParameterError(f"pem.sources: unknown source {bad[0]!r}; known: "
                            f"{', '.join(SOURCES)}")
    n = p["bridge"]["n_spans"]
    k = p["bridge"]["report_span"]
    if k and not 1 <= k <= n - 1:
        raise ParameterError(f"bridge.report_span = {k} must be between 1 and {n - 1} "
                            "(its right support must be a pier)")
    dask = p["run"]["dask"]
    if dask and not re.fullmatch(r"[a-z][a-z0-9+]*://\S+", dask):
        raise ParameterError(f"run.dask = {dask!r} must be a scheduler address like "
                             "tcp://host:8786, or empty for the local process pool")
    if p["solver"]["dt"] > p["cosim"]["step"] + 1e-15:
        raise ParameterError("solver.dt must not exceed cosim.step")
    ratio = p["cosim"]["step"] / p["solver"]["dt"]
    if abs(ratio - round(ratio)) > 1e-6:
        raise ParameterError("cosim.step must be a whole multiple of solver.dt")
    if p["run"]["output_every"] % int(round(ratio)):
        raise ParameterError(f"run.output_every = {p['run']['output_every']} must be a "
                             f"multiple of cosim.step / solver.dt = {int(round(ratio))}")
    if p["safety"]["output_every"] % int(round(ratio)):
        raise ParameterError(f"safety.output_every = {p['safety']['output_every']} must be "
                             f"0 or a multiple of cosim.step / solver.dt = "
                             f"{int(round(ratio))}")


def defaults() -> dict[str, dict[str, Any]]:
    """Plain nested dict of the default values."""
    return {sec: {k: copy.deepcopy(p.value) for k, p in table.items()}
            for sec, table in DEFAULTS.items()}
