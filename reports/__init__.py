"""Crossover QA, statistics, figures and the HTML report."""
