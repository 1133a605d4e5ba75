"""Intruder analysis: kinematics from run files, the Katsuragi-Durian fit, paper-style plots.

numpy, h5py and matplotlib only; no Taichi (importing this package never starts Taichi).

- :mod:`.kinematics`: :func:`load_run`, :func:`compute_kinematics`, stopping time, final depth,
  end oscillation, gas/contact force ratio, :func:`summary` and a sweep CSV writer.
- :mod:`.kd_fit`: the Katsuragi & Durian (2007) force law, its linear least-squares fit,
  closed-form penetration depth, RK4 integration, and the Uehara et al. (2003) scaling.
- :mod:`.plots`: :func:`plot_run` and :func:`plot_sweep` (Figs. 2-4 and 6-9 of Xu et al.
  2013), PNGs written headless.
"""
from .kd_fit import (KDFit, fit_kd, kd_acceleration, kd_integrate, kd_penetration_depth,
                     kd_v2_of_depth, uehara_depth)
from .kinematics import (Kinematics, NoContact, RunData, analyse_run, bed_surface_from_particles,
                         compute_kinematics, first_contact, force_ratio_stats, intruder_mass,
                         load_run, rest_time, run_kinematics, stopping_time, summary,
                         write_summary_csv)

__all__ = [
    "KDFit", "Kinematics", "NoContact", "RunData", "analyse_run", "bed_surface_from_particles",
    "first_contact", "fit_kd", "force_ratio_stats", "intruder_mass", "kd_acceleration",
    "kd_integrate", "kd_penetration_depth", "kd_v2_of_depth", "compute_kinematics", "load_run",
    "rest_time", "run_kinematics", "stopping_time", "summary", "uehara_depth",
    "write_summary_csv",
]
