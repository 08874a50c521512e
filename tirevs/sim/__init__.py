"""The plant simulator: the paper's truck on one or many wheels, scenarios, its bus traffic,
the demo."""
