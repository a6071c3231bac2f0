"""Offline study of recordings: analysis and report, figures, replay, the thesis's tables reproduced and the estimator
comparison."""
