"""The methods the paper compares with: WLS (Borges & Aldon) and IDC (Lu & Milios).

Each has a ``run_*(vector_map, scans, params, init_pose)`` returning a
:class:`~vecloc.baselines.common.BaselineRun` (per-scan poses, covariances, status, time), like
:func:`~vecloc.baselines.common.run_proposed` for the proposed method.
"""
