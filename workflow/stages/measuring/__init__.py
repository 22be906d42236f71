"""The measure stage's parts (the stage itself is :mod:`workflow.stages.measure`).

* :mod:`.measurable`: what is measured, one capture's data or the fused model, behind one
  interface (:class:`~.measurable.Measurable`), and which one an object is measured on;
* :mod:`.measurers`: one measurer per object type, registered by type in
  :data:`~.measurers.MEASURERS`, and the records they produce.
"""
