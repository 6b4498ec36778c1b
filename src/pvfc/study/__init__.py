"""Studies: grids and Monte Carlo samples of scenarios, run as Dask tasks, resumable."""

from pvfc.study.run import SweepResult, read_table, rerun_to_folder, rerun_variant, sweep
from pvfc.study.spec import Study, plan, read_study, study_preset_names

__all__ = ["Study", "SweepResult", "plan", "read_study", "read_table", "rerun_to_folder",
           "rerun_variant", "study_preset_names", "sweep"]  # fmt: skip
