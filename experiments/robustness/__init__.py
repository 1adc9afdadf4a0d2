"""Robustness of a final policy under conditions it was not searched on, its report, and its commands."""
