"""Learning and evaluation: policies, the shared evaluation harness, tabular Q-learning."""
