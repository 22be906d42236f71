"""Robust geometric fits for checking a model against measured dimensions (VDI/VDE 2634-style).

Every fit runs RANSAC on minimal samples, then least squares on the inliers (the one harness,
:func:`~.robust.ransac`), and reports how many points it used. Points are ``(N, 3)`` float
arrays in mm. Pure functions: no files, no YAML.

Quantities (ALGORITHMS.md section 6):

* sphere: probing error size = fitted minus true diameter; probing error form = range
  (max - min) of the radial residuals of the points used (:mod:`.sphere`).
* ball bar: sphere-spacing error = distance of the two fitted centres minus the true distance
  (:mod:`.sphere`).
* plane: flatness = range of the signed distances to the best-fit plane (:mod:`.plane`).
* box: three edge lengths from the visible faces (2 or 3) of an oriented box (:mod:`.box`), or
  from every face of a complete model (:mod:`.closed_box`).

Range statistics are taken after dropping the :data:`~.robust.RANGE_EXCLUDE` most extreme
fraction of the residuals, in the spirit of the guideline's allowance for excluding a small
share of outliers. Related: :mod:`workflow.core.outline` (a box's outline in the image),
:mod:`workflow.core.sampling` (surface samples, signed distances), and the board's square size
in :mod:`workflow.core.checkerboard`.

Import from the submodules (``from workflow.core.fit.sphere import fit_sphere``): this
package file imports nothing, so a stage's code digest covers only the fits it uses.
"""
