"""Web sign-in pieces the plant server and the operator's HMI share."""
