#version 330 core
// View-space normals for the G-buffer. pyrender substitutes NORMAL_LOC and
// INST_M_LOC with attribute locations and sets M (model), V (view), P (proj).
layout(location = 0) in vec3 position;
layout(location = NORMAL_LOC) in vec3 normal;
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;
uniform mat4 V;
uniform mat4 P;

out vec3 view_normal;

void main()
{
    mat4 MV = V * M * inst_m;
    gl_Position = P * MV * vec4(position, 1.0);
    // Inverse-transpose keeps normals perpendicular under non-uniform scale.
    view_normal = transpose(inverse(mat3(MV))) * normal;
}
