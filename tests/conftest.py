import os
import sys

import torch as th

sys.path.insert(0, os.path.dirname(__file__))
# Two cores here: one torch thread per test process keeps timings stable and avoids oversubscription.
th.set_num_threads(1)
