"""BOP19/BOP24 pose evaluation (VSD, MSSD, MSPD, AR; ADD, ADD-S, n° n cm; BOP24 mAP).

Never imports torch, reconstruct or regress: a leaderboard user installs it lightly. open3d (for VSD
rendering; its compiled extension only) and scipy (ADD-S) are imported only when needed.

Public API::

    from nerfpose.bop_eval import evaluate, load_eval_data
    from nerfpose.datasets.bop_io import load_results_csv
    out = evaluate(load_results_csv("m_lmo-test.csv"), "DATASETS_ROOT", "lmo", "test",
                   errors=("mssd", "mspd"), tasks=("bop19", "bop24"))
    out["bop19"]["bop19_average_recall_mssd"], out["bop24"]["bop24_mAP"]

Error functions (pure, vectorised over pose pairs) are in :mod:`nerfpose.bop_eval.errors`.
"""

from nerfpose.bop_eval.data import EvalData, load_eval_data  # noqa: F401
from nerfpose.bop_eval.evaluate import BOP19_ERRORS, KNOWN_ERRORS, evaluate, parse_errors  # noqa: F401
from nerfpose.bop_eval.results_check import check_results, parse_result_name  # noqa: F401
