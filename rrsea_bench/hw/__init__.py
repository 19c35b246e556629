"""The `hw` backend: the real bench's motor driver on CAN, encoders on serial, F/T on UDP."""
