"""`executive campaign`: many fault-injected missions on Ray, each judged by the simulator's ground truth."""
