//! rapier3d simulation of the crawler and the sphere, DQN training, evaluation.
