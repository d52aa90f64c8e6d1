// GLSL for PRT shading, generated per object for its SH order, channels and shells.
// The maths is docs/export.md's "Shading" section, evaluated per fragment.

export const MAX_LIGHTS = 8;
export const MAX_AREAS = 4;
export const AREA_SIDES = 8; // an Area light's polygon: at most 8 vertices (docs/export.md)

export const vertexShader = /* glsl */ `
  in vec3 prtTri;      // the triangle's three vertex indices (the same on its three corners)
  in vec3 prtBary;     // this corner's barycentric coordinates (1,0,0), (0,1,0) or (0,0,1)
  in vec2 prtUv;       // a texture bake: its UV map (extras.prt.texcoord), glTF's (u, 1 - v)
  // centroid: with multisampling (off by default, see prt.js) an edge pixel's centre may lie
  // outside its triangle; extrapolated coefficients there, clamped after the sum, were dark dots
  centroid out vec3 vWorld;
  centroid out vec3 vNormal;
  centroid out vec2 vUv;
  centroid out vec3 vBary;
  centroid out vec2 vPrtUv;
  flat out ivec3 vTri;
  void main() {
    vec4 world = modelMatrix * vec4(position, 1.0);
    vWorld = world.xyz;
    vNormal = normalize(transpose(inverse(mat3(modelMatrix))) * normal);
    vUv = uv;
    vBary = prtBary;
    vPrtUv = prtUv;
    vTri = ivec3(prtTri + 0.5);
    gl_Position = projectionMatrix * viewMatrix * world;
  }
`;

export function fragmentShader({ order, channels, shells, stored, bounce, texture = false }) {
  const nn = order * order;
  const per = Math.ceil(nn / 4);
  const slots = channels * per + stored * per;
  return /* glsl */ `
  #define ORDER ${order}
  #define NN ${nn}
  #define PER ${per}
  #define CHANNELS ${channels}
  #define SHELLS ${shells}
  #define STORED ${stored}
  #define SLOTS ${slots}
  #define BOUNCE ${bounce ? 1 : 0}
  #define TEXTURE ${texture ? 1 : 0}
  #define MAX_LIGHTS ${MAX_LIGHTS}
  #define MAX_AREAS ${MAX_AREAS}
  #define AREA_SIDES ${AREA_SIDES}
  precision highp float;
  precision highp int;
  precision highp sampler2D;
  uniform sampler2D uPrt;
  uniform int uPrtWidth;
  uniform vec3 uDistant[NN];
  uniform float uWindow[ORDER];
  uniform int uLightCount;
  uniform vec3 uLightPos[MAX_LIGHTS];
  uniform vec3 uLightPhi[MAX_LIGHTS];
  uniform float uLightRadius[MAX_LIGHTS];
  uniform float uLightSoft[MAX_LIGHTS];
  uniform vec3 uLightAxis[MAX_LIGHTS];  // a Spot's axis (the direction it shines along)
  uniform vec3 uLightCone[MAX_LIGHTS];  // a Spot's (cos(S/2), 1/((1 - cos(S/2)) b), 1); (0, 0, 0): a Point light
  uniform int uAreaCount;                             // LOCAL Area lights (DISTANT: in uDistant)
  uniform int uAreaSides[MAX_AREAS];
  uniform vec3 uAreaVerts[MAX_AREAS * AREA_SIDES];
  uniform vec3 uAreaNormal[MAX_AREAS];
  uniform vec3 uAreaRadiance[MAX_AREAS];
  uniform bool uDistantModel;
  uniform vec3 uCenter;
  uniform float uKnots[SHELLS];
  uniform vec3 uColor;
  uniform sampler2D uMap;
  uniform bool uHasMap;
  centroid in vec3 vWorld;
  centroid in vec3 vNormal;
  centroid in vec2 vUv;
  centroid in vec3 vBary;
  centroid in vec2 vPrtUv;
  flat in ivec3 vTri;
  layout(location = 0) out highp vec4 prtColor;
  #define gl_FragColor prtColor

  #if TEXTURE
  // docs/export.md, "Texture-target bakes": tile s at atlas coordinate uv * scale + offset, filtered
  // linearly here by four texel fetches (float textures need no filtering extension that way)
  uniform vec4 uTile[SLOTS];   // per slot (scale.x, scale.y, offset.x, offset.y)
  vec4 slotAt(int s) {
    ivec2 size = textureSize(uPrt, 0);
    vec2 p = (vPrtUv * uTile[s].xy + uTile[s].zw) * vec2(size) - 0.5;
    vec2 b = floor(p);
    vec2 f = p - b;
    ivec2 i0 = clamp(ivec2(b), ivec2(0), size - 1);
    ivec2 i1 = clamp(ivec2(b) + 1, ivec2(0), size - 1);
    vec4 low = mix(texelFetch(uPrt, i0, 0), texelFetch(uPrt, ivec2(i1.x, i0.y), 0), f.x);
    vec4 high = mix(texelFetch(uPrt, ivec2(i0.x, i1.y), 0), texelFetch(uPrt, i1, 0), f.x);
    return mix(low, high, f.y);
  }
  #else
  vec4 fetchSlot(int v, int s) {
    int i = v * SLOTS + s;
    return texelFetch(uPrt, ivec2(i % uPrtWidth, i / uPrtWidth), 0);
  }
  vec4 slotAt(int s) {
    return vBary.x * fetchSlot(vTri.x, s) + vBary.y * fetchSlot(vTri.y, s) + vBary.z * fetchSlot(vTri.z, s);
  }
  #endif

  // Real SH, Condon-Shortley phase, index l(l+1)+m, by normalised recurrences (no factorials).
  void shBasis(vec3 d, out float y[NN]) {
    float c[ORDER];
    float s[ORDER];
    c[0] = 1.0; s[0] = 0.0;                       // cos(m phi) sin^m(theta), sin(m phi) sin^m(theta)
    for (int m = 1; m < ORDER; m++) {
      c[m] = d.x * c[m - 1] - d.y * s[m - 1];
      s[m] = d.x * s[m - 1] + d.y * c[m - 1];
    }
    float pmm = 0.28209479177387814;              // normalised P_m^m / sin^m, m = 0
    for (int m = 0; m < ORDER; m++) {
      if (m > 0) pmm *= -sqrt(float(2 * m + 1) / float(2 * m));
      float p2 = 0.0;
      float p1 = pmm;
      for (int l = m; l < ORDER; l++) {
        float p;
        if (l == m) {
          p = pmm;
        } else if (l == m + 1) {
          p = sqrt(float(2 * m + 3)) * d.z * pmm;
        } else {
          float fl = float(l), fm = float(m);
          float a = sqrt((4.0 * fl * fl - 1.0) / (fl * fl - fm * fm));
          float b = sqrt(((fl - 1.0) * (fl - 1.0) - fm * fm) / (4.0 * (fl - 1.0) * (fl - 1.0) - 1.0));
          p = a * (d.z * p1 - b * p2);
        }
        if (l > m) { p2 = p1; p1 = p; }
        int i = l * (l + 1);
        if (m == 0) {
          y[i] = p;
        } else {
          y[i + m] = 1.4142135623730951 * p * c[m];
          y[i - m] = 1.4142135623730951 * p * s[m];
        }
      }
    }
  }

  // f_l of a cap seen with sin(alpha) = x (docs/export.md): stable forms, inside: (2, 0, ...).
  void capShape(float x, out float f[ORDER]) {
    if (x >= 1.0) {
      f[0] = 2.0;
      for (int l = 1; l < ORDER; l++) f[l] = 0.0;
      return;
    }
    float xs = clamp(x, 1e-12, 1.0 - 1e-7);
    float g = sqrt((1.0 - xs) * (1.0 + xs));
    f[0] = 1.0 / (1.0 + g);
    float p0 = 1.0, p1 = g, dp0 = 0.0, dp1 = 1.0;   // P_l, P_l' at g
    for (int l = 1; l < ORDER; l++) {
      f[l] = dp1 / float(l * (l + 1));
      float dp2 = dp0 + float(2 * l + 1) * p1;
      float p2 = (float(2 * l + 1) * g * p1 - float(l) * p0) / float(l + 1);
      dp0 = dp1; dp1 = dp2; p0 = p1; p1 = p2;
    }
  }

  // The clamped cosine's zonal factors a_l (docs/export.md).
  float clampedCosine(int l) {
    if (l == 0) return 3.141592653589793;
    if (l == 1) return 2.0943951023931953;
    if (l % 2 == 1) return 0.0;
    float central = 1.0;
    for (int k = 2; k <= l; k += 2) central *= float(k - 1) / float(k);
    float sign = (l / 2) % 2 == 1 ? 1.0 : -1.0;
    return 6.283185307179586 * sign / (float(l + 2) * float(l - 1)) * central;
  }

  // Cycles' spot cone: a smoothstep in cos(theta) (docs/export.md, "A Spot light").
  float spotEdge(float theta, vec2 cone) {
    float t = clamp((cos(clamp(theta, 0.0, 3.141592653589793)) - cone.x) * cone.y, 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
  }
  // The cone factor for the unit direction lightToPoint, averaged over the light's angular radius
  // asin(x) by three angles (weights 1/4, 1/2, 1/4).
  float spotCone(vec3 lightToPoint, vec3 axis, vec2 cone, float x) {
    float gamma = acos(clamp(dot(lightToPoint, axis), -1.0, 1.0));
    float b = asin(min(x, 1.0)) * 0.7071067811865476;
    return 0.25 * spotEdge(abs(gamma - b), cone) + 0.5 * spotEdge(gamma, cone) + 0.25 * spotEdge(gamma + b, cone);
  }

  // An Area light seen from p: its solid angle (returned) and the direction of its irradiance
  // vector (dir), 0 where p is not on its emitting side (docs/export.md, "An Area light").
  float areaCap(int ai, vec3 p, out vec3 dir) {
    int k = uAreaSides[ai];
    int base = ai * AREA_SIDES;
    vec3 mean = vec3(0.0);
    for (int j = 0; j < AREA_SIDES; j++) if (j < k) mean += uAreaVerts[base + j];
    mean /= float(k);
    dir = vec3(0.0);
    if (dot(p - mean, uAreaNormal[ai]) <= 0.0) return 0.0;
    vec3 a0 = uAreaVerts[base] - p;
    float l0 = length(a0), omega = 0.0;
    for (int j = 1; j < AREA_SIDES - 1; j++) {      // fan of triangles: Van Oosterom and Strackee
      if (j + 1 >= k) break;
      vec3 aj = uAreaVerts[base + j] - p, an = uAreaVerts[base + j + 1] - p;
      float lj = length(aj), ln = length(an);
      omega += 2.0 * atan(dot(a0, cross(aj, an)), l0 * lj * ln + dot(a0, aj) * ln + dot(aj, an) * l0 + dot(an, a0) * lj);
    }
    vec3 e = vec3(0.0);
    for (int j = 0; j < AREA_SIDES; j++) {
      if (j >= k) break;
      vec3 aj = normalize(uAreaVerts[base + j] - p), an = normalize(uAreaVerts[base + (j + 1) % k] - p);
      vec3 c = cross(aj, an);
      float lc = length(c);
      if (lc > 0.0) e += 0.5 * atan(lc, dot(aj, an)) * c / lc;
    }
    if (dot(e, mean - p) < 0.0) e = -e;
    if (!(length(e) > 0.0)) return 0.0;
    dir = normalize(e);
    return abs(omega);
  }

  #if SHELLS > 1
  // A LOCAL light's transfer dot with the distance shells at s = d − r (d − r of the sphere that
  // holds an Area light): the zero shell (the unshadowed transfer, by the addition theorem) and the
  // stored shells blended linearly in log distance; y is the light's basis times its cap shape f.
  vec3 shellLight(float s, vec3 n, vec3 w, float f[ORDER], float y[NN], float S[SHELLS * NN], float T[CHANNELS * NN]) {
    float sd = clamp(s, -1e30, 1e30);
    float ell = log(max(sd, 1e-30));
    float pl0 = 1.0, pl1 = dot(n, w), u = 0.0;
    for (int l = 0; l < ORDER; l++) {
      float pl = l == 0 ? 1.0 : pl1;
      u += clampedCosine(l) / 3.141592653589793 * f[l] * float(2 * l + 1) / 12.566370614359172 * pl;
      if (l >= 1) {
        float pn = (float(2 * l + 1) * dot(n, w) * pl1 - float(l) * pl0) / float(l + 1);
        pl0 = pl1; pl1 = pn;
      }
    }
    float sum = clamp(1.0 - sd / uKnots[0], 0.0, 1.0) * u;
    for (int k = 1; k <= SHELLS; k++) {
      float rise = k == 1 ? clamp(sd / uKnots[0], 0.0, 1.0)
                          : clamp((ell - log(uKnots[k - 2])) / (log(uKnots[k - 1]) - log(uKnots[k - 2])), 0.0, 1.0);
      float wk = rise;
      if (k < SHELLS) wk = min(rise, clamp((log(uKnots[k]) - ell) / (log(uKnots[k]) - log(uKnots[k - 1])), 0.0, 1.0));
      float dotk = 0.0;
      for (int i = 0; i < NN; i++) dotk += S[(k - 1) * NN + i] * y[i];
      sum += wk * dotk;
    }
    vec3 lam = vec3(sum);
    #if BOUNCE
    // what the transfer holds beyond the direct infinite shell (interreflected bakes), unshadowed by shells
    for (int ch = 0; ch < CHANNELS; ch++) {
      float extra = 0.0;
      for (int i = 0; i < NN; i++) extra += (T[ch * NN + i] - S[(SHELLS - 1) * NN + i]) * y[i];
      if (CHANNELS == 1) lam += vec3(extra); else lam[ch] += extra;
    }
    #endif
    return lam;
  }
  #endif

  // The shell distance of an Area light from p: |c − p| − r, c the mean of its vertices and r the
  // farthest vertex from c (the sphere that holds it), as a Point light's d − r.
  float areaShellDistance(int ai, vec3 p) {
    int k = uAreaSides[ai];
    int base = ai * AREA_SIDES;
    vec3 mean = vec3(0.0);
    for (int j = 0; j < AREA_SIDES; j++) if (j < k) mean += uAreaVerts[base + j];
    mean /= float(k);
    float r = 0.0;
    for (int j = 0; j < AREA_SIDES; j++) if (j < k) r = max(r, length(uAreaVerts[base + j] - mean));
    return length(mean - p) - r;
  }

  void main() {
    float T[CHANNELS * NN];
    for (int s = 0; s < CHANNELS * PER; s++) {
      vec4 v = slotAt(s);
      int ch = s / PER, k = (s % PER) * 4;
      for (int j = 0; j < 4; j++) if (k + j < NN) T[ch * NN + k + j] = v[j];
    }
    vec3 total = vec3(0.0);
    for (int i = 0; i < NN; i++) {
      #if CHANNELS == 3
      total += uDistant[i] * vec3(T[i], T[NN + i], T[2 * NN + i]);
      #else
      total += uDistant[i] * T[i];
      #endif
    }
    #if SHELLS > 1
    float S[SHELLS * NN];
    for (int s = 0; s < STORED * PER; s++) {
      vec4 v = slotAt(CHANNELS * PER + s);
      int sh = s / PER, k = (s % PER) * 4;
      for (int j = 0; j < 4; j++) if (k + j < NN) S[sh * NN + k + j] = v[j];
    }
    #if STORED < SHELLS
    for (int i = 0; i < NN; i++) S[(SHELLS - 1) * NN + i] = T[i];   // the infinite shell is the transfer
    #endif
    #endif
    vec3 n = normalize(vNormal);
    vec3 at = uDistantModel ? uCenter : vWorld;
    float y[NN];
    float f[ORDER];
    for (int li = 0; li < MAX_LIGHTS; li++) {
      if (li >= uLightCount) break;
      vec3 v = uLightPos[li] - at;
      float d = max(length(v), 1e-9);
      vec3 w = v / d;
      float r = uLightRadius[li];
      float q = max(sqrt(d * d + uLightSoft[li] * r * r), 1e-9);
      float reach = max(q, r);
      vec3 amp = uLightPhi[li] / (reach * reach);
      if (uLightCone[li].z > 0.5) amp *= spotCone(-w, uLightAxis[li], uLightCone[li].xy, r / q);
      capShape(r / q, f);
      for (int l = 0; l < ORDER; l++) f[l] *= uWindow[l];
      shBasis(w, y);
      for (int l = 0; l < ORDER; l++) for (int m = -l; m <= l; m++) y[l * (l + 1) + m] *= f[l];
      vec3 lam = vec3(0.0);
      bool plain = true;
      #if SHELLS > 1
      if (!uDistantModel) {
        plain = false;
        lam = shellLight(d - r, n, w, f, y, S, T);
      }
      #endif
      if (plain) {
        for (int ch = 0; ch < CHANNELS; ch++) {
          float dt = 0.0;
          for (int i = 0; i < NN; i++) dt += T[ch * NN + i] * y[i];
          if (CHANNELS == 1) lam = vec3(dt); else lam[ch] = dt;
        }
      }
      total += amp * lam;
    }
    for (int ai = 0; ai < MAX_AREAS; ai++) {        // the equivalent cap (no window), with the shells
      if (ai >= uAreaCount) break;
      vec3 dir;
      float omega = areaCap(ai, vWorld, dir);
      if (!(omega > 0.0)) continue;
      float h = clamp(omega / 6.283185307179586, 0.0, 1.0);
      float x = sqrt(max(h * (2.0 - h), 0.0));
      capShape(x, f);
      shBasis(dir, y);
      for (int l = 0; l < ORDER; l++) for (int m = -l; m <= l; m++) y[l * (l + 1) + m] *= f[l];
      vec3 lam = vec3(0.0);
      #if SHELLS > 1
      lam = shellLight(areaShellDistance(ai, vWorld), n, dir, f, y, S, T);
      #else
      for (int ch = 0; ch < CHANNELS; ch++) {
        float dt = 0.0;
        for (int i = 0; i < NN; i++) dt += T[ch * NN + i] * y[i];
        if (CHANNELS == 1) lam = vec3(dt); else lam[ch] = dt;
      }
      #endif
      total += uAreaRadiance[ai] * (6.283185307179586 * x * x) * lam;
    }
    vec3 albedo = uColor;
    if (uHasMap) albedo *= texture(uMap, vUv).rgb;
    gl_FragColor = vec4(albedo * max(total, vec3(0.0)), 1.0);
    #include <colorspace_fragment>
  }
`;
}
