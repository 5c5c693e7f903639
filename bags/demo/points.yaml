measure_axis: x
reference_length_mm: 3500.0
points:
- id: P1
  role: blade
  x: 733.6397
  y: 124.2708
  size: 32
- id: P2
  role: blade
  x: 743.1559
  y: 228.3156
  size: 32
- id: P3
  role: blade
  x: 752.7431
  y: 332.3708
  size: 32
- id: P4
  role: blade
  x: 762.3783
  y: 436.4376
  size: 32
- id: P5
  role: blade
  x: 772.0395
  y: 540.5175
  size: 32
- id: F1
  role: fixed
  x: 357.5472
  y: 194.5526
  size: 48
- id: F2
  role: fixed
  x: 357.8853
  y: 569.1731
  size: 48
