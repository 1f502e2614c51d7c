#version 330 core
// Writes the unit view-space normal, octahedrally encoded at 16 bits per
// coordinate into the 8-bit RGBA target: (R, G) = hi, lo byte of e.x and
// (B, A) = hi, lo byte of e.y. 8-bit RGB would cost ~0.4 degrees; this
// costs ~0.003. The encoding is decoded in vsao_torch.render.
in vec3 view_normal;
uniform vec3 color;  // set by pyrender's SEG pass; unused
out vec4 frag_color;

vec2 oct_encode(vec3 n)
{
    // Project onto the octahedron |x|+|y|+|z| = 1, fold the lower half over.
    vec2 p = n.xy / (abs(n.x) + abs(n.y) + abs(n.z));
    if (n.z < 0.0) {
        vec2 s = vec2(p.x >= 0.0 ? 1.0 : -1.0, p.y >= 0.0 ? 1.0 : -1.0);
        p = (1.0 - abs(p.yx)) * s;
    }
    return p * 0.5 + 0.5;
}

void main()
{
    uvec2 q = uvec2(round(clamp(oct_encode(normalize(view_normal)), 0.0, 1.0) * 65535.0));
    uvec2 hi = q >> 8u;
    uvec2 lo = q & 255u;
    frag_color = vec4(float(hi.x), float(lo.x), float(hi.y), float(lo.y)) / 255.0 + 0.0 * color.x;
}
