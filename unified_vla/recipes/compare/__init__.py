"""``uvla compare``: presets through the same recipe, data, budget and evaluation (recipe, runner, report)."""
