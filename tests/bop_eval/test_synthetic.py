"""The synthetic BOP generators' shared rules."""

from __future__ import annotations

import numpy as np


def test_image_targets_count_visible_instances():
    """Both synthetic generators write the targets of an image by one rule (synthetic.image_targets)."""
    from nerfpose.bop_eval.synthetic import image_targets
    from nerfpose.datasets.bop_io import GtInfo, GtInstance

    def info(v):
        return GtInfo(bbox_obj=(-1,) * 4, bbox_visib=(-1,) * 4, px_count_all=10, px_count_valid=10,
                      px_count_visib=int(10 * v), visib_fract=v)

    insts = [GtInstance(obj_id=o, R=np.eye(3), t=np.zeros(3)) for o in (5, 2, 5, 7, 2)]
    got = image_targets(3, 9, insts, [info(v) for v in (0.5, 0.1, 0.9, 0.05, 0.0999)])
    assert [(t.scene_id, t.im_id, t.obj_id, t.inst_count) for t in got] == [(3, 9, 2, 1), (3, 9, 5, 2)]
