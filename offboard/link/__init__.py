"""MAVLink side of the controller: setpoint encoders (and, with issue 5, connection and telemetry)."""
