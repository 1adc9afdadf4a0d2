"""The paper's figures (Figs. 3-6), the gait cycles and human data they draw, and video of a recorded rollout."""
