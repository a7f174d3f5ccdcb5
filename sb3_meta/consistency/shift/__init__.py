"""
Distribution shift between a study's train and test conditions: task-space measures (Wasserstein distance,
the fraction outside the train support) and VariBAD's learned shift (``measures``).
"""
