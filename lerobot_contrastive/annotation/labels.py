"""What a quality value means: the one threshold between good and bad demonstrations.

`lerobot-contrastive-annotate` writes `quality.label` as 1 (good) or 0 (bad) and `quality.score` in [0, 1]; every
reader that splits samples into good and bad (the policy's contrast, ambient baseline and logs, the index of
same-state negatives, the preprocessor's label check) compares against `GOOD_THRESHOLD`. Imports nothing.
"""

# A sample whose quality is >= GOOD_THRESHOLD is good, below it bad.
GOOD_THRESHOLD = 0.5
