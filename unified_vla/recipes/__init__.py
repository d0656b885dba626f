"""Recipes: chains of stages with their budgets, and the evaluation of what they train.

``budgets`` (the numbers each recipe spends), ``chain`` (data preparation, a preset's chain of stages, one stage
kept or resumed, evaluating a checkpoint), ``demo`` (``uvla demo``'s staged recipe), ``results`` (``make
results``), ``results_rl`` (``make results-rl``) and ``compare`` (``uvla compare``). The CLI only picks one and
prints its table; library code below never imports this package.
"""
