"""Training the EscortE network's parts: the detector, the ReID head, the action head."""
