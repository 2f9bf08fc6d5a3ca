# The three shipped missions on the happy path with the ptam estimator: 100 flight seeds each
# (case j flies mission j % 3), on the simulator, with each mission's own ground. No faults.
name: nominal
seed: 2011

missions:
  - {path: ../emav_window.yaml}
  - {path: ../hover_60s.yaml}
  - {path: ../rect_loop.yaml}

estimators:
  - {name: ptam, cases: 300}
