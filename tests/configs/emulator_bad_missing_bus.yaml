# expect: bus
scenario:
  duration_s: 5
