# expect: stepper.failsafe_step
bus: {interface: virtual, channel: test}
stepper:
  failsafe_step: 9
