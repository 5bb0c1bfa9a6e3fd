"""Training: the recipe schema (and, as issue 4 proceeds, the recipe runners)."""

from plume_rl.training.recipe import ALGORITHMS, RecipeConfig, available_recipes, load_recipe

__all__ = ["ALGORITHMS", "RecipeConfig", "available_recipes", "load_recipe"]
