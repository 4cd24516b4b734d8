"""policy-search-suite: policy search and imitation learning on robot arms.

Importing the package registers the suite's gymnasium environments (`psuite/...`).
"""

from policysearch import envs as envs  # registers gymnasium ids

__version__ = "0.1.0"
