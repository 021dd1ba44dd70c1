"""The synthetic capture generator, a stage: a producer of captures (board frames) with exact BOP ground truth.

:mod:`.generate` (``make_capture``, ``SynthConfig``), :mod:`.objects` (built-in and mesh objects),
:mod:`.scene` (the basic ray-cast renderer), :mod:`.pbr` (Mitsuba 3 path tracing), :mod:`.cli`
(``nerfpose synth``). It uses the board of :mod:`nerfpose.capture.board`, :mod:`nerfpose.render` and the
BOP writers of :mod:`nerfpose.datasets`; no other stage imports it (tests and benchmarks do).
"""
