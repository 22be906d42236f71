"""Offscreen pictures for the report.

* :mod:`workflow.render.mesh` -- pyvista renders of a mesh from named views, shaded or coloured
  by depth, by source (matched / filled) or by signed error against a reference.
* :mod:`workflow.render.images` -- 2D figures: the rectified pair with epipolar lines, disparity
  and confidence maps with colour bars, object regions on the left image.
* :mod:`workflow.render.calibration` -- the calibration stage's reprojection-error chart and board
  coverage images (OpenCV drawing).

pyvista and matplotlib are imported inside the functions (they are slow to import).
"""
