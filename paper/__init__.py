"""The paper's constants, shared by every side: Table 1's models and the control
period (:mod:`paper.arx`)."""
