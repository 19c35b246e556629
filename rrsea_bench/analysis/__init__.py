"""From a recorded log to metrics and figures: the analyses, the metrics as pure functions, the
declared measurements, the plots.
"""
