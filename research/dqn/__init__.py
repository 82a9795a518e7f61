"""DQN trainers: the vectorised curriculum, the bus curriculum, pre-training, policies per history, the sweep."""
