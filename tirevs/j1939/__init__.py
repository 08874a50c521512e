"""SAE J1939 on the bus: identifiers, the DBC codec (the only cantools user), address claim."""
