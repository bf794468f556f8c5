"""Device drivers behind the protocols in `protocols.py`; vendor SDKs are imported only inside their driver."""
