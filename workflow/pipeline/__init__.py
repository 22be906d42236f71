"""Running a project: configuration, stage order, cache keys, the run itself.

Layer between the command line (:mod:`workflow.cli`, above) and the stages
(:mod:`workflow.stages`, below); it imports nothing heavy (no cv2, open3d, pyvista), so
``workflow check`` and ``workflow status`` stay fast.

* :mod:`workflow.pipeline.config` -- read and validate ``project.yaml`` completely before anything
  runs (one-line errors naming file, line, key and fix).
* :mod:`workflow.pipeline.runner` -- order the active stages by their declared inputs, resolve
  each input role to the stage that fills it (``disparity=planefill|match``), decide which stages
  are out of date and why, run them into temporary folders and move the results into place, one
  run per project at a time (``work/.run.lock``), and write ``work/lock.json`` and
  ``work/manifest.json``.
* :mod:`workflow.pipeline.tasks` -- one stage (or one capture of a per-capture stage) of one
  project as a task any process can run; the merge of per-capture outputs.
* :mod:`workflow.pipeline.batch` -- ``workflow batch``: many projects on a Dask cluster, one
  runner per project in a thread, the stages' work as tasks (docs/batch.md).
* :mod:`workflow.pipeline.cache` -- stage keys from their ingredients (code digests of the stage's
  own modules, parameters, upstream output digests, project files, runner records, library
  versions), file digests memoised by stat signature, and the stated reason for a rerun.

Digests that stages need themselves (the calibration session cache) live below, in
:mod:`workflow.io.digest`; the file locks in :mod:`workflow.io.locks`.
"""
