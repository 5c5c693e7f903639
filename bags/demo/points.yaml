measure_axis: x
reference_length_mm: 3500.0
points:
- id: P1
  role: blade
  x: 727.5966
  y: 58.5675
  size: 32
- id: P2
  role: blade
  x: 738.5143
  y: 179.0368
  size: 32
- id: P3
  role: blade
  x: 749.6
  y: 299.5159
  size: 32
- id: P4
  role: blade
  x: 760.8188
  y: 420.0071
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
