"""The batch arithmetic's constants as 0-d numpy arrays.

numpy takes a 0-d array operand in about 0.5 µs where a Python float costs it 0.8 µs (the float
is converted on every operation), and the result is the same number. The batch test bed runs
about sixty small operations per sub-step, so its constants are kept in this form.
"""

import numpy as np

ZERO, HALF, ONE, MINUS_ONE = np.array(0.0), np.array(0.5), np.array(1.0), np.array(-1.0)
