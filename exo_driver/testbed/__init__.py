"""The report's linear test bed and its experiments (Table 3) and robustness grid: one FAM, one pump, one controller."""
