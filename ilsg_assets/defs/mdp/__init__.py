"""MDP: a drop's raw tables become (s, a, r, s') transitions; all drops become the dataset."""
