"""The paper's exact settings (Tables 2 and 3), for RL Zoo's ``--conf-file``."""
