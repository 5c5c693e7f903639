measure_axis: x
reference_length_mm: 3500.0
points:
- id: P1
  role: blade
  x: 733.5298
  y: 124.2768
  size: 32
- id: P2
  role: blade
  x: 743.0304
  y: 228.3224
  size: 32
- id: P3
  role: blade
  x: 752.6486
  y: 332.3758
  size: 32
- id: P4
  role: blade
  x: 762.3561
  y: 436.4388
  size: 32
- id: P5
  role: blade
  x: 772.1163
  y: 540.5134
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
